"""AffordGen library: plain Python (no Dagster) for every stage of the pipeline.

Read the modules in the order of the paper: conventions, meshes, canonicalisation, correspondence,
trajectories, rendering, episodes, policy, evaluation.
"""

__version__ = "0.1.0"
