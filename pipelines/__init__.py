"""Dagster wiring of AffordGen: Definitions, jobs, sensors, schedules and resources."""
