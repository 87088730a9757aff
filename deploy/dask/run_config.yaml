# Run config that sends one run's steps to a Dask cluster whatever the deployment's default
# (pipelines/executors.py): the launchpad, or `dagster job launch -c deploy/dask/run_config.yaml`.
execution:
  config:
    dask:
      address:
        env: AFFORDGEN_DASK_SCHEDULER
      retries:
        enabled: {}
