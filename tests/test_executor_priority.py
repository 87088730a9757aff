"""The Dask tasks' priority: how long each step took when it last materialised its asset (longest first)."""

import time

import dagster as dg

from pipelines.executors import expected_step_seconds


@dg.asset(partitions_def=dg.StaticPartitionsDefinition(["a", "b", "c"]))
def slow_partition(context: dg.AssetExecutionContext) -> None:
    time.sleep(1.3 if context.partition_key == "b" else 0.0)


@dg.asset
def never_run() -> None:
    raise AssertionError("not materialised here")


def test_a_step_is_expected_to_take_what_it_took_last_time():
    with dg.instance_for_test() as instance:
        key = dg.AssetKey("slow_partition")
        assert expected_step_seconds(instance, "slow_partition", [key]) == 0  # no history: no priority
        assert dg.materialize([slow_partition], instance=instance, partition_key="a").success
        assert expected_step_seconds(instance, "slow_partition", [key]) == 0
        assert dg.materialize([slow_partition], instance=instance, partition_key="b").success
        # the latest materialisation of any partition decides, from the instance's own step records
        assert expected_step_seconds(instance, "slow_partition", [key]) == 1
        assert expected_step_seconds(instance, "never_run", [dg.AssetKey("never_run")]) == 0
        assert expected_step_seconds(instance, "slow_partition", [dg.AssetKey("never_run"), key]) == 1
        # a partition materialised before: its own last duration, whatever ran since
        assert expected_step_seconds(instance, "slow_partition", [key], "a") == 0
        assert expected_step_seconds(instance, "slow_partition", [key], "b") == 1
        assert expected_step_seconds(instance, "slow_partition", [key], "c") == 1  # never: any partition's
