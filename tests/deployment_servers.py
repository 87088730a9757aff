"""Real servers for the deployment tests: a throwaway PostgreSQL and a Dask cluster of separate processes.

PostgreSQL: ``initdb`` into a temporary folder and ``pg_ctl start`` on a free localhost port, once per
session; each test gets a database of its own. The binaries come from ``AFFORDGEN_PG_BIN``, ``PATH``, or
Debian's ``postgresql-<version>`` layout. PostgreSQL refuses to run as root, so as root the server runs as
the unprivileged ``postgres`` user (the Debian package creates it) from a folder that user owns. Without
the binaries the tests skip with one line; with ``AFFORDGEN_REQUIRE_POSTGRES=1`` (``.ci/run``) they fail.

Dask: ``dask scheduler`` and ``dask worker`` started from the command line, exactly as on other machines,
each in its own process group so that teardown stops exactly the processes it started.
"""

from __future__ import annotations

import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from pipelines.processes import stop_process_group

REPO_ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
#: Debian's layout (``apt-get install postgresql-15``): the server binaries are not on PATH.
DEBIAN_PG_ROOT = Path("/usr/lib/postgresql")
PG_USER = "dagster"
#: SQLAlchemy 2.1 reads a bare ``postgresql://`` as psycopg 3; dagster-postgres ships psycopg2.
SQLALCHEMY_SCHEME = "postgresql+psycopg2"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def find_pg_bin() -> Path | None:
    """The folder holding ``initdb`` and ``pg_ctl``, or None. ``AFFORDGEN_PG_BIN``, when set, is the only
    place looked at (so setting it to an empty folder shows what a machine without PostgreSQL does)."""
    candidates = []
    if os.environ.get("AFFORDGEN_PG_BIN"):
        folder = Path(os.environ["AFFORDGEN_PG_BIN"])
        return folder if (folder / "initdb").is_file() and (folder / "pg_ctl").is_file() else None
    if shutil.which("initdb"):
        candidates.append(Path(shutil.which("initdb")).parent)  # type: ignore[arg-type]
    versions = sorted(DEBIAN_PG_ROOT.glob("*/bin"), key=lambda p: int(p.parent.name) if p.parent.name.isdigit() else 0)
    candidates.extend(reversed(versions))
    for folder in candidates:
        if (folder / "initdb").is_file() and (folder / "pg_ctl").is_file():
            return folder
    return None


def _unavailable(reason: str) -> None:
    if os.environ.get("AFFORDGEN_REQUIRE_POSTGRES") == "1":
        pytest.fail(f"AFFORDGEN_REQUIRE_POSTGRES=1 but {reason}", pytrace=False)
    pytest.skip(reason)


@dataclass
class PostgresServer:
    """A running throwaway server; ``database()`` makes a fresh, empty database and returns its URL."""

    bin_dir: Path
    data_dir: Path
    port: int
    run_as: str | None

    def _cmd(self, *args: str) -> list[str]:
        return ["runuser", "-u", self.run_as, "--", *args] if self.run_as else list(args)

    def start(self, log: Path) -> None:
        options = (f"-p {self.port} -c listen_addresses=127.0.0.1 -c unix_socket_directories='{self.data_dir}' "
                   "-c fsync=off -c synchronous_commit=off -c full_page_writes=off -c max_connections=300")
        subprocess.run(self._cmd(str(self.bin_dir / "initdb"), "-D", str(self.data_dir), "-U", PG_USER,
                                 "--auth=trust", "-E", "UTF8", "--no-sync"),
                       check=True, capture_output=True, timeout=120)
        result = subprocess.run(self._cmd(str(self.bin_dir / "pg_ctl"), "start", "-w", "-t", "60", "-D",
                                          str(self.data_dir), "-o", options, "-l", str(self.data_dir / "server.log")),
                                capture_output=True, text=True, timeout=90)
        if result.returncode != 0:
            server_log = (self.data_dir / "server.log")
            log.write_text(result.stdout + result.stderr + (server_log.read_text() if server_log.exists() else ""))
            raise RuntimeError(f"pg_ctl start failed ({result.returncode}); see {log}")

    def stop(self) -> None:
        subprocess.run(self._cmd(str(self.bin_dir / "pg_ctl"), "stop", "-w", "-m", "fast", "-D", str(self.data_dir)),
                       capture_output=True, timeout=60)

    def url(self, database: str = "postgres", scheme: str = SQLALCHEMY_SCHEME) -> str:
        return f"{scheme}://{PG_USER}@127.0.0.1:{self.port}/{database}"

    def database(self) -> str:
        """A new database; its URL names the psycopg2 driver (SQLAlchemy 2.1's default is psycopg 3)."""
        import psycopg2

        name = f"affordgen_{uuid.uuid4().hex[:10]}"
        conn = psycopg2.connect(self.url(scheme="postgresql"))
        try:
            conn.autocommit = True
            with conn.cursor() as cursor:
                cursor.execute(f'CREATE DATABASE "{name}"')
        finally:
            conn.close()
        return self.url(name)


@pytest.fixture(scope="session")
def postgres_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[PostgresServer]:
    """One PostgreSQL server for the session (about 3 s to initdb and start)."""
    bin_dir = find_pg_bin()
    if bin_dir is None:
        _unavailable("PostgreSQL server binaries (initdb, pg_ctl) not found: apt-get install postgresql-15, "
                     "or set AFFORDGEN_PG_BIN")
    assert bin_dir is not None
    run_as = None
    made_outside_tmp_path = None
    if os.geteuid() == 0:
        try:
            user = pwd.getpwnam("postgres")
        except KeyError:
            _unavailable("running as root and no 'postgres' user to run PostgreSQL as (it refuses root)")
        run_as = "postgres"
        # pytest's tmp_path is private to root (0700 parents): the server's folder must be its user's.
        made_outside_tmp_path = Path(tempfile.mkdtemp(prefix="affordgen-pg-"))
        os.chown(made_outside_tmp_path, user.pw_uid, user.pw_gid)
        data_dir = made_outside_tmp_path / "data"
        subprocess.run(["runuser", "-u", "postgres", "--", "mkdir", "-m", "0700", str(data_dir)], check=True)
    else:
        data_dir = tmp_path_factory.mktemp("postgres") / "data"
    server = PostgresServer(bin_dir, data_dir, free_port(), run_as)
    server.start(tmp_path_factory.mktemp("postgres_log") / "start.log")
    try:
        yield server
    finally:
        server.stop()
        if made_outside_tmp_path is not None:
            shutil.rmtree(made_outside_tmp_path, ignore_errors=True)


@pytest.fixture
def postgres_url(postgres_server: PostgresServer) -> str:
    """A fresh database on the session's server, as a URL."""
    return postgres_server.database()


def write_postgres_instance(home: Path, url: str) -> Path:
    """A DAGSTER_HOME whose run, event-log and schedule storage is Postgres (like deploy/dask/dagster.yaml,
    with the URL written in rather than read from the environment)."""
    home.mkdir(parents=True, exist_ok=True)
    (home / "dagster.yaml").write_text(
        "storage:\n"
        "  postgres:\n"
        f"    postgres_url: {url}\n"
        "run_coordinator:\n"
        "  module: dagster._core.run_coordinator\n"
        "  class: DefaultRunCoordinator\n"
        "telemetry:\n"
        "  enabled: false\n"
    )
    return home


@dataclass
class DaskCluster:
    """``dask scheduler`` and ``dask worker`` processes, started from the command line."""

    address: str
    processes: list[subprocess.Popen] = field(default_factory=list)

    def worker_pids(self) -> dict[str, int]:
        """Worker address -> the pid of the process that runs its tasks (the nanny's child)."""
        from dask.distributed import Client

        with Client(self.address, timeout=30) as client:
            return client.run(os.getpid)

    def stop(self) -> None:
        for process in reversed(self.processes):  # workers first, then the scheduler
            stop_process_group(process)


def start_dask_cluster(workers: int, env: Mapping[str, str], logs: Path) -> DaskCluster:
    """A scheduler on a free localhost port and ``workers`` single-threaded workers (one process each)."""
    logs.mkdir(parents=True, exist_ok=True)
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    cluster = DaskCluster(address)

    def spawn(name: str, args: list[str], extra: Mapping[str, str] | None = None) -> None:
        with open(logs / f"{name}.log", "wb") as log:
            cluster.processes.append(subprocess.Popen(args, env={**env, **(extra or {})}, cwd=REPO_ROOT, stdout=log,
                                                      stderr=subprocess.STDOUT, start_new_session=True))

    try:
        # as scripts/dask_local.sh starts it: one task per one-thread worker, the rest queued longest first
        spawn("scheduler", [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                            "--no-dashboard"], {"DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0"})
        for i in range(workers):
            spawn(f"worker{i}", [str(BIN / "dask"), "worker", address, "--name", f"worker{i}", "--nworkers", "1",
                                 "--nthreads", "1", "--no-dashboard", "--death-timeout", "60",
                                 "--local-directory", str(logs / f"worker{i}")])
        from dask.distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(workers, timeout=90)
    except BaseException:
        cluster.stop()
        raise
    return cluster


def wait_for(predicate, timeout: float, what: str, interval: float = 0.5,
             process: subprocess.Popen | None = None, log: Path | None = None):
    """Poll ``predicate`` until it returns something truthy; fail naming ``what`` after ``timeout`` s, or
    at once when ``process`` (whose output is in ``log``) has ended."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process is not None and process.poll() is not None and not predicate():
            tail = log.read_text(errors="replace")[-3000:] if log is not None and log.exists() else ""
            raise AssertionError(f"{process.args[:3]} exited {process.returncode} before {what}:\n{tail}")
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
