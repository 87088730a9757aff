"""The baselines' data, made through the same graph as AffordGen's (docs/baselines.md).

DemoGen-style: the task's source mesh alone, its own annotated points, replayed at many poses over the
task's full pose range. CPGen-style: copies of the source mesh stretched per axis over the range of the
category's bounding boxes, their points moved with the stretch, one pose each. Both go through the same
generation (``trajectories.generate_for_mesh``), the same renderer (``episodes.render.render_episodes``)
and then the same dataset assembly, trainer and evaluator as AffordGen's data, so a difference in the
results is a difference in the data.

Modules: ``stretch`` (the stretch range and its per-copy draws), ``meshes`` (a transformed copy of the
source: mesh, sidecar, hulls), ``plans`` (which meshes and how many poses a method generates),
``generate`` (the plan through the generation library), ``episodes`` (through the renderer) and
``selection`` (which episodes a recipe of the method takes).
"""

#: The baseline methods, in the order the tables list them (their seed offsets: ``conventions``).
BASELINE_METHODS = ("demogen", "cpgen")
