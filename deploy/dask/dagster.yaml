# The Dagster instance of a scale-out deployment: runs, the event log and schedules in PostgreSQL.
# Every process reads the same one: the webserver, the daemon, each run and each Dask worker (a worker
# gets the instance from the run, then connects to the database itself). scripts/dask_local.sh copies this
# file into DAGSTER_HOME (storage/deploy/dagster_home); on other machines copy it there yourself.
storage:
  postgres:
    # e.g. postgresql+psycopg2://dagster:PASSWORD@db-host:5432/dagster. Name the driver: SQLAlchemy 2.1
    # reads a bare postgresql:// as psycopg 3, and dagster-postgres installs psycopg2.
    postgres_url:
      env: DAGSTER_PG_URL

# Runs wait in a queue in the database; the daemon (`dagster dev`, or `dagster-daemon run`) starts them.
run_coordinator:
  module: dagster._core.run_coordinator
  class: QueuedRunCoordinator
  config:
    max_concurrent_runs: 8

telemetry:
  enabled: false
