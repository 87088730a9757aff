"""A small code location for the deployment tests, loaded by file (``dagster ... -f``) in every process.

It holds the project's real ``mug/canonical_meshes`` asset and ``mug_meshes_job`` (built as
``pipelines.definitions`` builds them, with the same resources and the deployment's executor), without
the rest of the graph: the full code location takes about 10 s to import, and a backfill imports it in
every run process and every Dask worker. ``fault_probe`` is a step that can be killed on purpose: it
writes its output folder atomically (``affordgen_ops.storage.atomic_directory``), says which process
runs it, and waits for the test's go-ahead before it finishes.
"""

import os
import time
from pathlib import Path

import dagster as dg

from affordgen_ops.storage import atomic_directory, write_bytes_atomic
from assets.canonical_meshes import build_canonical_meshes_asset
from assets.resources import StorageRoot
from pipelines.jobs import build_category_job
from pipelines.resources import default_executor, default_resources

CATEGORY = "mug"
FAULT_STAGE = "fault_probe"
FAULT_PARTITION = "part_a"
#: Where the probe says it started (``started-<pid>``) and waits for ``release``.
SIGNALS = "signals"
RELEASE = "release"
PARTS = {"first.txt": "written before the wait\n", "second.txt": "written after the wait\n"}

canonical_meshes = build_canonical_meshes_asset(CATEGORY)


@dg.asset(key=FAULT_STAGE, partitions_def=dg.StaticPartitionsDefinition([FAULT_PARTITION]))
def fault_probe(context: dg.AssetExecutionContext, storage: StorageRoot) -> dg.MaterializeResult:
    """Writes two files into one atomic folder, waiting between them until ``<storage>/signals/release``."""
    root = Path(storage.root)
    target = root / FAULT_STAGE / context.partition_key
    signals = root / SIGNALS
    with atomic_directory(target) as tmp:
        (tmp / "first.txt").write_text(PARTS["first.txt"])
        write_bytes_atomic(signals / f"started-{os.getpid()}", str(tmp).encode())
        deadline = time.monotonic() + 120
        while not (signals / RELEASE).exists():
            if time.monotonic() > deadline:
                raise dg.Failure(f"{signals / RELEASE} never appeared")
            time.sleep(0.1)
        (tmp / "second.txt").write_text(PARTS["second.txt"])
    return dg.MaterializeResult(metadata={"pid": os.getpid(), "path": dg.MetadataValue.path(str(target))})


defs = dg.Definitions(
    assets=[canonical_meshes, fault_probe],
    jobs=[build_category_job(CATEGORY, [canonical_meshes])],
    resources=default_resources(),
    executor=default_executor(),
)
