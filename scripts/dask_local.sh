#!/usr/bin/env bash
# A Dask + PostgreSQL deployment of AffordGen on this one machine (docs/deployment.md).
#
#   scripts/dask_local.sh up [WORKERS]   PostgreSQL, `dask scheduler` and WORKERS (2) `dask worker` processes
#                                        (0: the database and scheduler only)
#   scripts/dask_local.sh exec CMD...    CMD with the deployment's environment (e.g. .venv/bin/dagster ...)
#   eval "$(scripts/dask_local.sh env)"  the same variables, for an interactive shell
#   scripts/dask_local.sh status         what runs
#   scripts/dask_local.sh down           stop what `up` started
#
# Everything lives under storage/deploy/ (ignored by git): the database (pg/), DAGSTER_HOME
# (dagster_home/, with deploy/dask/dagster.yaml), the logs and pid files. PostgreSQL refuses to run as
# root, so as root it runs as the `postgres` user. PostgreSQL's server binaries are a system package:
# as root, `up` installs postgresql-15 with apt-get where they are missing (otherwise it prints the
# command). On several machines run the same `dask worker` command on each one instead (docs/deployment.md).
# Ports: AFFORDGEN_PG_PORT (55432) and AFFORDGEN_DASK_PORT (8786), both on 127.0.0.1 only.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
BIN="$ROOT/.venv/bin"
STATE="$ROOT/storage/deploy"
PG_PORT="${AFFORDGEN_PG_PORT:-55432}"
DASK_PORT="${AFFORDGEN_DASK_PORT:-8786}"
PG_URL="postgresql+psycopg2://dagster@127.0.0.1:$PG_PORT/dagster"
SCHEDULER="tcp://127.0.0.1:$DASK_PORT"

die() { echo "[deploy] ERROR: $*" >&2; exit 1; }
log() { echo "[deploy] $*" >&2; }

print_env() {
    cat <<EOF
export DAGSTER_HOME="$STATE/dagster_home"
export DAGSTER_PG_URL="$PG_URL"
export AFFORDGEN_EXECUTOR=dask
export AFFORDGEN_DASK_SCHEDULER="$SCHEDULER"
export AFFORDGEN_STORAGE_ROOT="${AFFORDGEN_STORAGE_ROOT:-$ROOT/storage}"
EOF
}

pg_bin() {
    local d
    for d in "${AFFORDGEN_PG_BIN:-}" "$(dirname "$(command -v initdb 2>/dev/null || echo /nonexistent/initdb)")" \
             $(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -rV); do
        [ -n "$d" ] && [ -x "$d/initdb" ] && [ -x "$d/pg_ctl" ] && { echo "$d"; return 0; }
    done
    return 1
}
# as_pg CMD...: CMD as the unprivileged user PostgreSQL must run as.
as_pg() { if [ "$(id -u)" -eq 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi; }

start_bg() {  # start_bg NAME CMD...: a process in its own session, its pid in $STATE/NAME.pid
    local name="$1"; shift
    setsid "$@" >"$STATE/logs/$name.log" 2>&1 < /dev/null &
    echo $! >"$STATE/$name.pid"
}
alive() { [ -f "$STATE/$1.pid" ] && kill -0 "$(cat "$STATE/$1.pid")" 2>/dev/null; }

up() {
    local workers="${1:-2}" pg
    [ -x "$BIN/dask" ] || die "no $BIN/dask: run make setup first"
    if ! pg="$(pg_bin)"; then
        [ "$(id -u)" -eq 0 ] || die "PostgreSQL server binaries not found; as root run:
    apt-get update && apt-get install -y --no-install-recommends postgresql-15
(or set AFFORDGEN_PG_BIN to a folder holding initdb and pg_ctl)"
        log "installing postgresql-15 (apt-get)"
        DEBIAN_FRONTEND=noninteractive apt-get update -q >/dev/null
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends postgresql-15 >/dev/null
        pg="$(pg_bin)" || die "postgresql-15 is installed but initdb is still not found"
    fi
    mkdir -p "$STATE/logs" "$STATE/dagster_home"
    cp deploy/dask/dagster.yaml "$STATE/dagster_home/dagster.yaml"
    eval "$(print_env)"

    if [ ! -f "$STATE/pg/data/PG_VERSION" ]; then
        log "initdb $STATE/pg/data"
        mkdir -p "$STATE/pg"
        if [ "$(id -u)" -eq 0 ]; then
            id postgres >/dev/null 2>&1 || die "running as root and there is no 'postgres' user for PostgreSQL"
            chown postgres "$STATE/pg"
            as_pg test -x "$STATE/pg" || die "the postgres user cannot reach $STATE (a parent folder is private)"
        fi
        as_pg "$pg/initdb" -D "$STATE/pg/data" -U dagster --auth=trust -E UTF8 >"$STATE/logs/initdb.log"
    fi
    if ! as_pg "$pg/pg_ctl" status -D "$STATE/pg/data" >/dev/null 2>&1; then
        log "PostgreSQL on 127.0.0.1:$PG_PORT"
        as_pg "$pg/pg_ctl" start -w -D "$STATE/pg/data" -l "$STATE/pg/server.log" \
            -o "-p $PG_PORT -c listen_addresses=127.0.0.1 -c unix_socket_directories='$STATE/pg'" >/dev/null
    fi
    "$BIN/python" - "$PG_PORT" <<'PY'
import sys, psycopg2
conn = psycopg2.connect(host="127.0.0.1", port=int(sys.argv[1]), user="dagster", dbname="postgres")
conn.autocommit = True
with conn.cursor() as cur:
    cur.execute("SELECT 1 FROM pg_database WHERE datname = 'dagster'")
    if cur.fetchone() is None:
        cur.execute("CREATE DATABASE dagster")
PY
    if ! alive scheduler; then
        log "dask scheduler on $SCHEDULER"
        # one task per one-thread worker: the rest wait on the scheduler, longest first (pipelines/executors.py)
        DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION=1.0 \
            start_bg scheduler "$BIN/dask" scheduler --host 127.0.0.1 --port "$DASK_PORT" --no-dashboard
    fi
    local i
    for i in $(seq 1 "$workers"); do
        alive "worker$i" && continue
        log "dask worker $i (one process, one thread)"
        start_bg "worker$i" "$BIN/dask" worker "$SCHEDULER" --name "worker$i" --nworkers 1 --nthreads 1 \
            --no-dashboard --local-directory "$STATE/dask/worker$i"
    done
    [ "$workers" -gt 0 ] && "$BIN/python" - "$SCHEDULER" "$workers" <<'PY'
import sys
from dask.distributed import Client
with Client(sys.argv[1], timeout=60) as client:
    client.wait_for_workers(int(sys.argv[2]), timeout=120)
    print(f"[deploy] {len(client.scheduler_info()['workers'])} workers on {sys.argv[1]}", file=sys.stderr)
PY
    log "up. Run commands with: scripts/dask_local.sh exec .venv/bin/dagster ..."
}

down() {
    local f pid pg
    for f in "$STATE"/worker*.pid "$STATE"/scheduler.pid; do
        [ -f "$f" ] || continue
        pid="$(cat "$f")"
        kill -- "-$pid" 2>/dev/null || true  # its session's process group: the nanny and its worker
        rm -f "$f"
    done
    if [ -f "$STATE/pg/data/PG_VERSION" ] && pg="$(pg_bin)"; then
        as_pg "$pg/pg_ctl" stop -w -m fast -D "$STATE/pg/data" >/dev/null 2>&1 || true
    fi
    log "down (the database stays in $STATE/pg; remove $STATE to start afresh)"
}

status() {
    local f
    for f in "$STATE"/*.pid; do
        [ -f "$f" ] || continue
        if kill -0 "$(cat "$f")" 2>/dev/null; then echo "$(basename "$f" .pid): running"; else echo "$(basename "$f" .pid): stopped"; fi
    done
    if pg="$(pg_bin)" && [ -f "$STATE/pg/data/PG_VERSION" ]; then
        as_pg "$pg/pg_ctl" status -D "$STATE/pg/data" >/dev/null 2>&1 && echo "postgres: running" || echo "postgres: stopped"
    fi
}

case "${1:-}" in
    up) up "${2:-2}" ;;
    exec) shift; [ $# -gt 0 ] || die "exec needs a command"; eval "$(print_env)"; exec "$@" ;;
    down) down ;;
    env) print_env ;;
    status) status ;;
    *) echo "usage: scripts/dask_local.sh up [WORKERS] | exec CMD... | env | status | down" >&2; exit 2 ;;
esac
