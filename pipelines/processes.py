"""Stopping the service processes a deployment command starts (the backfill CLI and the code server it
leaves behind, Dask schedulers and workers), used by the deployment tests and the backfill benchmark."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time


def stop_process_group(process: subprocess.Popen, grace: float = 15) -> None:
    """End a process started with ``start_new_session=True`` and whatever it left in its group (SIGTERM,
    then SIGKILL after ``grace`` seconds), then reap it: only the processes the caller started."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGTERM)
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline:
        try:
            os.killpg(process.pid, 0)
        except ProcessLookupError:
            break
        process.poll()  # reap the leader, if it is ours and has ended
        time.sleep(0.2)
    else:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        process.wait(timeout=10)
