"""How an asset fails on bad input: one line, in the run's log and as the failure's description."""

from __future__ import annotations

import dagster as dg

from affordgen_ops.errors import AffordGenError


def one_line_failure(context: dg.AssetExecutionContext, exc: AffordGenError) -> dg.Failure:
    """The error folded onto one line, logged, as a failure not worth retrying (the input is what is wrong)."""
    line = " ".join(str(exc).split())
    context.log.error(line)
    return dg.Failure(description=line, allow_retries=False)
