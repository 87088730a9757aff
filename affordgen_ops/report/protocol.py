"""The protocols behind ``affordgen protocol``: what each preset runs, and what that costs on this machine.

A ``ProtocolPreset`` names the tasks, the training-set recipes (one per method and budget,
``conventions.DATASET_RECIPES``), how much data each stage makes, the policy preset and its training
steps, and the evaluation (poses per mesh, unseen meshes, seed). ``plan_counts`` turns a preset into the
work it implies (generation attempts, episodes, training steps, rollouts); ``estimate`` prices that work
with the figures measured on this project's shared 2-core CPU (``CPU_COSTS``, each with where it was
measured), as a low and a high wall time. Nothing here runs anything: ``pipelines.protocol`` does, through
the assets.

``cpu`` is mug-hang with AffordGen 3x3 (the bundled mugs have three seen meshes), DemoGen-style 1x9 and
CPGen-style 9x1 (the same 9 demonstrations), ``cpu`` policies of 1000 steps, and 10 poses on the source mug
and on 4 unseen mugs per method (150 rollouts; the bundled library has one unseen mug, so three generated
mugs with ground-truth sidecars make up the four, ``prepare_eval_meshes``). Priced with ``CPU_COSTS``
(``estimate``; ``affordgen protocol --preset cpu --dry-run`` prints the same table):

====================  ============================================  =========  ==========
stage                 work                                          low (min)  high (min)
====================  ============================================  =========  ==========
source demonstration  1 expert episode with clouds, 685 steps             0.8         3.4
meshes                canonical + correspondences, 5 mugs                 0.1         4.0
trajectories          15 AffordGen + 30 baseline attempts                 1.9        11.6
episodes              27 to 45 trajectories x 685 frames                  3.4        35.4
policies              3 x 1000 steps x 2.2-2.6 s                        110.0       130.0
evaluation            150 rollouts of 685-1000 steps                     51.4       337.5
total                                                                   167.6       522.0
====================  ============================================  =========  ==========

Two small runs of this chain (one method each, 20-step policies, 2 rollouts) took 341 s and 229 s against
low estimates of 236 s and 216 s: expect the low end, about 3 hours, not the issue's 90 minutes. Training
is what does not fit: everything else is about 58 minutes at the low figures, which leaves 32 minutes for
three policies, 294 steps each at 2.2 s a step (``max_policy_steps``; ``affordgen protocol --policy-steps``).
The 4 unseen meshes x 10 poses are kept. At the docs' older figures (a camera frame 0.7-1.0 s) the 120
unseen rollouts alone would be 120 x 86 frames x 0.7 s = 120 minutes. ``gpu`` is the paper's scale; its
wall time is not estimated, as no GPU figure has been measured here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from affordgen_ops.conventions import DATASET_RECIPES, TASKS
from affordgen_ops.errors import AffordGenError
from affordgen_ops.evaluation.limits import STEP_LIMITS


@dataclass(frozen=True)
class ProtocolPreset:
    """One protocol: tasks, recipes and the size of every stage."""

    name: str
    tasks: tuple[str, ...]
    recipes: tuple[str, ...]  #: ``DATASET_RECIPES`` keys, one per method and budget
    policy_preset: str  #: ``policy.config.PRESETS`` key
    policy_steps: int | None  #: None: the preset's
    poses: int = 10  #: evaluation start poses per mesh
    unseen_meshes: int = 4
    seen_meshes: int = 0
    eval_workers: int = 1
    source_episodes: int = 1
    #: attempts per demonstration a recipe needs (failures, and a margin), for AffordGen and the baselines
    attempt_margin: float = 1.6
    #: extra seen meshes beyond a recipe's count, so a mesh whose every attempt fails does not sink it
    mesh_margin: float = 0.0
    #: library seed of the meshes generated to make up ``unseen_meshes`` when the library has fewer
    eval_mesh_seed: int = 7001
    description: str = ""

    def __post_init__(self) -> None:
        for task in self.tasks:
            if task not in TASKS:
                raise AffordGenError(f"preset {self.name}: unknown task {task!r}")
        for recipe in self.recipes:
            if recipe not in DATASET_RECIPES:
                raise AffordGenError(f"preset {self.name}: unknown recipe {recipe!r}")

    def only(self, tasks: list[str]) -> ProtocolPreset:
        from dataclasses import replace

        return replace(self, tasks=tuple(tasks))

    def attempts(self, demos: int) -> int:
        """Generation attempts for ``demos`` successful ones."""
        return max(demos + 2, math.ceil(demos * self.attempt_margin))

    def affordgen_recipes(self) -> list[str]:
        return [r for r in self.recipes if DATASET_RECIPES[r].method == "affordgen"]

    def baseline_demos(self, method: str) -> int:
        """Attempts of a baseline method: enough for its largest recipe."""
        need = [DATASET_RECIPES[r].demonstrations for r in self.recipes if DATASET_RECIPES[r].method == method]
        return self.attempts(max(need)) if need else 0

    def trajectory_poses(self) -> list[int]:
        """Poses per seen mesh, by rank in the plan's mesh order: a mesh gets the most any AffordGen recipe
        that may pick it needs (``episodes.dataset.select_affordgen`` takes meshes with enough episodes)."""
        tiers = [(math.ceil(DATASET_RECIPES[r].meshes * (1 + self.mesh_margin)),
                  self.attempts(DATASET_RECIPES[r].demos_per_mesh)) for r in self.affordgen_recipes()]
        count = max((n for n, _ in tiers), default=0)
        return [max(p for n, p in tiers if i < n) for i in range(count)]


#: The presets; see the module docstring for the CPU one's arithmetic.
PRESETS: dict[str, ProtocolPreset] = {
    "cpu": ProtocolPreset(
        "cpu", ("mug-hang",), ("affordgen_3x3", "demogen_1x9", "cpgen_9x1"), "cpu", 1000,
        poses=10, unseen_meshes=4, seen_meshes=0, eval_workers=2, source_episodes=1,
        description="mug-hang, 9 demonstrations per method, cpu policies of 1000 steps, 10 poses on the source "
                    "and 4 unseen mugs"),
    "gpu": ProtocolPreset(
        "gpu", tuple(TASKS),
        ("affordgen_20x50", "affordgen_50x20", "affordgen_100x10", "affordgen_1000x1", "demogen_1x1000",
         "cpgen_1000x1"), "full", None,
        poses=10, unseen_meshes=20, seen_meshes=0, eval_workers=8, source_episodes=3, mesh_margin=0.1,
        description="the paper's scale: every task, the 20x50/50x20/100x10/1000x1 grid and the baselines at "
                    "1000 demonstrations, full policies (100k steps), 10 poses on 20 unseen meshes"),
}


def get_preset(name: str) -> ProtocolPreset:
    if name not in PRESETS:
        raise AffordGenError(f"unknown protocol preset {name!r} (expected one of {', '.join(PRESETS)})")
    return PRESETS[name]


@dataclass(frozen=True)
class CostFigures:
    """Wall seconds per unit of work on this project's shared 2-core CPU, (low, high).

    Low: measured on 2026-12-17 by running the protocol's own chain (``pipelines.protocol.run_protocol`` on
    mug-hang, ``demogen_1x9`` then ``affordgen_3x3``, 20-step policies, 1 pose on the source and one unseen
    mug; load average about 2.5) and ``affordgen policy rollout --workers 2`` (4 rollouts). High: the figures
    the docs measured under heavier load (load average 8-9).
    """

    #: a rollout's control step, observation (a camera frame per 8 steps), act() and physics included:
    #: low 4 x 1000 steps in about 120 s with 2 workers (30 ms; one worker: 33 s a 1000-step rollout); high a
    #: 0.7-1.0 s camera frame per 8 steps plus ~10 ms of physics (docs/evaluation.md, "Cost")
    rollout_step_s: tuple[float, float] = (0.030, 1.0 / 8 + 0.01)
    #: a source demonstration step with its cloud: low 51 s for 685 steps (run included); high docs/episodes.md
    source_step_s: tuple[float, float] = (0.074, 0.3)
    #: one generation attempt: low 28 s for 11 DemoGen-style mug-hang attempts (AffordGen's: 21 s for 5);
    #: high 124 s / 8 (docs/baselines.md)
    attempt_s: tuple[float, float] = (2.5, 15.5)
    #: an episode frame rendered from a trajectory: low 76 s for 10 mug-hang episodes (~685 frames each);
    #: high 30 s / 435 frames (docs/baselines.md, "Cost")
    episode_frame_s: tuple[float, float] = (0.011, 30.0 / 435)
    #: one mesh's canonicalisation and correspondences: about 1 s canonical only, 5-16 s with correspondences
    #: (the first run loads the feature model); high: three times that, for load
    mesh_s: tuple[float, float] = (1.0, 48.0)
    #: one training step at batch 64 (``cpu`` preset): 2.2 s of CPU time (docs/policy.md); 2.6 s measured
    #: (20 steps in 53 s, start included)
    train_step_s: dict[str, tuple[float, float]] = field(default_factory=lambda: {"cpu": (2.2, 2.6)})


CPU_COSTS = CostFigures()
#: Control steps of the expert's demonstration, per task (docs/evaluation.md: knife 350, mug-hang 685);
#: a task not measured is taken as half its step limit (the limits are about twice the expert's).
EXPERT_STEPS: dict[str, int] = {"mug-hang": 685, "knife-cut": 350}
OBSERVE_EVERY = 8  #: a DP3 policy's action chunk: one camera frame per 8 control steps


def expert_steps(task: str) -> int:
    return EXPERT_STEPS.get(task, STEP_LIMITS[task] // 2)


@dataclass
class PlanCounts:
    """The work a preset implies for one task."""

    task: str
    meshes: int  #: library meshes canonicalised (the category's, for CPGen's boxes) -- the library's count
    trajectory_attempts: int
    baseline_attempts: int
    episodes_low: int  #: the recipes' demonstrations (every attempt that is needed succeeds)
    episodes_high: int  #: every attempt succeeds and is rendered
    training_steps: int
    rollouts: int


def plan_counts(preset: ProtocolPreset, task: str, library_meshes: int = 5,
                eval_groups: int | None = None) -> PlanCounts:
    """Counts for ``task``: ``library_meshes`` of its category, ``eval_groups`` meshes evaluated per recipe
    (default: the source mesh of an in-category task and ``unseen_meshes``)."""
    from affordgen_ops.policy.config import PRESETS as POLICY_PRESETS

    spec = TASKS[task]
    poses = preset.trajectory_poses()
    baseline = sum(preset.baseline_demos(m) for m in ("demogen", "cpgen"))
    demos = sum(DATASET_RECIPES[r].demonstrations for r in preset.recipes)
    steps = preset.policy_steps or int(POLICY_PRESETS[preset.policy_preset]["steps"])
    meshes = eval_groups if eval_groups is not None else (
        preset.unseen_meshes + preset.seen_meshes + (1 if spec.source_category == spec.category else 0))
    return PlanCounts(task, library_meshes, sum(poses), baseline, demos, sum(poses) + baseline,
                      steps * len(preset.recipes), meshes * preset.poses * len(preset.recipes))


@dataclass
class Estimate:
    """Low and high wall seconds per stage; ``None`` where no figure exists for the preset's hardware."""

    lines: list[tuple[str, str, float | None, float | None]]  #: (stage, work, low s, high s)

    @property
    def low_s(self) -> float | None:
        values = [lo for _, _, lo, _ in self.lines]
        return None if any(v is None for v in values) else sum(values)

    @property
    def high_s(self) -> float | None:
        values = [hi for _, _, _, hi in self.lines]
        return None if any(v is None for v in values) else sum(values)

    def to_json(self) -> dict:
        def minutes(s: float | None) -> float | None:
            return None if s is None else round(s / 60, 1)

        return {"stages": [{"stage": s, "work": w, "low_min": minutes(lo), "high_min": minutes(hi)}
                           for s, w, lo, hi in self.lines],
                "total_low_min": minutes(self.low_s), "total_high_min": minutes(self.high_s)}

    def markdown(self) -> str:
        def fmt(s: float | None) -> str:
            return "not estimated" if s is None else f"{s / 60:.1f}"

        rows = ["| stage | work | low (min) | high (min) |", "| --- | --- | ---: | ---: |"]
        rows += [f"| {s} | {w} | {fmt(lo)} | {fmt(hi)} |" for s, w, lo, hi in self.lines]
        rows.append(f"| **total** | | {fmt(self.low_s)} | {fmt(self.high_s)} |")
        return "\n".join(rows)


def estimate(preset: ProtocolPreset, costs: CostFigures = CPU_COSTS,
             library_meshes: dict[str, int] | int = 5) -> Estimate:
    """The preset's wall time on this machine, per stage. Low: the low figures, as few successes as the
    recipes need, rollouts as long as the expert's demonstration; high: the high figures, every attempt
    rendered, every rollout to the step limit."""
    lines: list[tuple[str, str, float | None, float | None]] = []
    train = costs.train_step_s.get(preset.policy_preset)
    for task in preset.tasks:
        count = library_meshes.get(task, 5) if isinstance(library_meshes, dict) else library_meshes
        c = plan_counts(preset, task, count)
        steps, limit = expert_steps(task), STEP_LIMITS[task]
        attempts = c.trajectory_attempts + c.baseline_attempts
        per_policy = c.training_steps // len(preset.recipes)
        lines += [
            (f"{task}: source demonstration", f"{preset.source_episodes} expert episode(s) with clouds, {steps} steps",
             preset.source_episodes * steps * costs.source_step_s[0],
             preset.source_episodes * steps * costs.source_step_s[1]),
            (f"{task}: meshes", f"canonical + correspondences, {c.meshes} meshes",
             c.meshes * costs.mesh_s[0], c.meshes * costs.mesh_s[1]),
            (f"{task}: trajectories", f"{c.trajectory_attempts} AffordGen + {c.baseline_attempts} baseline attempts",
             attempts * costs.attempt_s[0], attempts * costs.attempt_s[1]),
            (f"{task}: episodes", f"{c.episodes_low} to {c.episodes_high} trajectories x {steps} frames",
             c.episodes_low * steps * costs.episode_frame_s[0], c.episodes_high * steps * costs.episode_frame_s[1]),
            (f"{task}: policies", f"{len(preset.recipes)} x {per_policy} steps ({preset.policy_preset})",
             None if train is None else c.training_steps * train[0],
             None if train is None else c.training_steps * train[1]),
            (f"{task}: evaluation", f"{c.rollouts} rollouts of {steps}-{limit} steps, {preset.eval_workers} workers",
             c.rollouts * steps * costs.rollout_step_s[0], c.rollouts * limit * costs.rollout_step_s[1]),
        ]
    if preset.policy_preset != "cpu":  # every figure above is the CPU's; a GPU run has none measured
        lines = [(s, w, None, None) for s, w, _, _ in lines]
    return Estimate(lines)


def max_policy_steps(preset: ProtocolPreset, minutes: float, costs: CostFigures = CPU_COSTS) -> int:
    """The most training steps per policy for the preset to take ``minutes`` at the low figures (0: none)."""
    from dataclasses import replace

    rest = estimate(replace(preset, policy_steps=1), costs).low_s
    train = costs.train_step_s.get(preset.policy_preset)
    if rest is None or train is None:
        return 0
    other = rest - len(preset.recipes) * len(preset.tasks) * train[0]
    return max(0, int((minutes * 60 - other) / (len(preset.recipes) * len(preset.tasks) * train[0])))


#: First file index of the meshes generated for evaluation (``mug_900.obj`` ...): no bundled key is near it.
EVAL_MESH_START_INDEX = 900


def library_unseen(library: Path, category: str) -> list[Path]:
    """The library's unseen meshes of ``category`` that no task records its source on (evaluation's order)."""
    from affordgen_ops.conventions import MESH_EXTENSIONS, mesh_partition_key, mesh_split, source_keys

    folder = Path(library) / category
    files = sorted(p for p in folder.iterdir() if p.suffix.lower().lstrip(".") in MESH_EXTENSIONS) \
        if folder.is_dir() else []
    return [p for p in files if mesh_split(mesh_partition_key(p.name)) == "unseen"
            and mesh_partition_key(p.name) not in source_keys(category)]


def prepare_eval_meshes(library: Path, task: str, count: int, out_dir: Path, seed: int) -> Path | None:
    """None when the library has ``count`` unseen meshes of the task's category; else ``out_dir`` holding them
    (mesh and sidecar copied) made up to ``count`` with generated meshes that have ground-truth sidecars
    (``meshes.library.write_library_entry``, library seed ``seed``, indices from 900). Never tuned on: the
    same seed gives the same files, kept when already there."""
    import shutil

    from affordgen_ops.conventions import SIDECAR_SUFFIX
    from affordgen_ops.meshes.library import library_path, write_library_entry
    from affordgen_ops.storage import atomic_path

    category = TASKS[task].category
    have = library_unseen(library, category)
    if len(have) >= count:
        return None
    out_dir = Path(out_dir)
    for path in have[:count]:
        for source in (path, path.with_suffix(SIDECAR_SUFFIX)):
            if source.is_file() and not (out_dir / source.name).is_file():
                with atomic_path(out_dir / source.name) as tmp:
                    shutil.copyfile(source, tmp)
    for index in range(EVAL_MESH_START_INDEX, EVAL_MESH_START_INDEX + count - len(have)):
        if not library_path(out_dir, category, index).is_file():
            write_library_entry(category, seed, index, out_dir)
    return out_dir
