"""One dynamic partitions definition per mesh category (``meshes_mug``, ...), shared by every task."""

from __future__ import annotations

from functools import cache

import dagster as dg

from affordgen_ops.conventions import CATEGORIES, partitions_def_name


@cache
def mesh_partitions(category: str) -> dg.DynamicPartitionsDefinition:
    """The partitions of a category: one per mesh file, keyed by ``conventions.mesh_partition_key``."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}")
    return dg.DynamicPartitionsDefinition(name=partitions_def_name(category))
