"""One dynamic partitions definition per mesh category (``meshes_mug``, ...), shared by every task."""

from __future__ import annotations

from functools import cache

import dagster as dg

from affordgen_ops.conventions import CATEGORIES, DATASET_RECIPES, partitions_def_name


@cache
def mesh_partitions(category: str) -> dg.DynamicPartitionsDefinition:
    """The partitions of a category: one per mesh file, keyed by ``conventions.mesh_partition_key``."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}")
    return dg.DynamicPartitionsDefinition(name=partitions_def_name(category))


#: One static partition per training-set recipe (``conventions.DATASET_RECIPES``): ``<task>/dataset``,
#: ``<task>/policy`` and ``<task>/evaluation`` share it, so one recipe is one dataset, one checkpoint and
#: one evaluation.
dataset_partitions = dg.StaticPartitionsDefinition(list(DATASET_RECIPES))
