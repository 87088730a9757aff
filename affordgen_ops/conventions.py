"""Conventions every stage shares: units, frames, categories, keypoint names, tasks, partition keys.

Stages only meet through what is written here, so nothing below is redefined elsewhere.

Units and frames
----------------
- Metres, radians, right-handed frames. Quaternions are (w, x, y, z) unless a library forces
  another order at its boundary; such a boundary says so where it converts.
- Raw frame: the frame a mesh file arrives in (any unit, any pose).
- Canonical frame, per category: z up, the object resting on z = 0, its footprint (the x/y extent of
  its axis-aligned bounding box) centred on the origin, in metres. One direction is fixed per
  category (``CANONICAL_DIRECTION``). Every canonical mesh keeps its 4x4 ``raw_to_canonical``
  (a similarity: rotation times uniform scale, plus offset).
- World frame: the simulator's, z up, the table top at z = 0.
"""

from __future__ import annotations

import hashlib
import re
import unicodedata
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Final

import numpy as np

# --------------------------------------------------------------------------------------------
# Categories
# --------------------------------------------------------------------------------------------

#: Categories a robot manipulates.
MANIPULATED_CATEGORIES: Final = ("teapot", "mug", "knife", "saw", "handbag", "shoe")
#: Categories the manipulated object acts upon.
GOAL_CATEGORIES: Final = ("cup", "mug_rack", "food_block", "shoe_rack")
CATEGORIES: Final = MANIPULATED_CATEGORIES + GOAL_CATEGORIES

#: The direction fixed per category in its canonical frame (z is always up).
CANONICAL_DIRECTION: Final[dict[str, str]] = {
    "teapot": "+x toward the spout, handle at -x",
    "mug": "+x toward the handle",
    "knife": "lying flat, long axis x with the blade toward +x, cutting edge toward -y",
    "saw": "lying flat, long axis x with the blade toward +x, teeth toward -y",
    "handbag": "+x across the bag's width, handle up",
    "shoe": "+x toward the toe",
    "cup": "rotationally symmetric about z, opening up",
    "mug_rack": "post along z, prong pointing toward +x",
    "food_block": "long axis x",
    "shoe_rack": "long axis x, shelves facing -y",
}

#: Rotations about the canonical z axis that map a category onto itself, in degrees. A rotation
#: error is measured modulo these. "continuous" means any rotation about z.
SYMMETRIES_ABOUT_Z: Final[dict[str, tuple[float, ...] | str]] = {
    "teapot": (0.0,),
    "mug": (0.0,),
    "knife": (0.0,),
    "saw": (0.0,),
    "handbag": (0.0, 180.0),
    "shoe": (0.0,),
    "cup": "continuous",
    "mug_rack": (0.0,),
    "food_block": (0.0, 180.0),
    "shoe_rack": (0.0, 180.0),
}


@dataclass(frozen=True)
class SizeRange:
    """Allowed size of a category's canonical bounding-box diagonal, in metres.

    Canonicalisation uses it to decide the metric scale of a mesh that arrives in unknown units;
    the asset checks use it to flag meshes whose scale came out implausible.
    """

    min_m: float
    max_m: float

    @property
    def nominal_m(self) -> float:
        return (self.min_m * self.max_m) ** 0.5

    def contains(self, diagonal_m: float, tolerance: float = 0.0) -> bool:
        return self.min_m * (1 - tolerance) <= diagonal_m <= self.max_m * (1 + tolerance)


#: Per-category plausible bounding-box diagonal (metres). Configurable in canonicalisation.
SIZE_RANGES: Final[dict[str, SizeRange]] = {
    "teapot": SizeRange(0.15, 0.40),
    "mug": SizeRange(0.09, 0.22),
    "knife": SizeRange(0.15, 0.40),
    "saw": SizeRange(0.25, 0.70),
    "handbag": SizeRange(0.25, 0.70),
    "shoe": SizeRange(0.20, 0.40),
    "cup": SizeRange(0.07, 0.20),
    "mug_rack": SizeRange(0.15, 0.50),
    "food_block": SizeRange(0.04, 0.20),
    "shoe_rack": SizeRange(0.40, 1.20),
}

# --------------------------------------------------------------------------------------------
# Keypoints
# --------------------------------------------------------------------------------------------

#: Named keypoints per category: ground truth on generated meshes, transferred on all others.
KEYPOINTS: Final[dict[str, tuple[str, ...]]] = {
    "teapot": ("handle_grip", "spout_tip"),
    "mug": ("handle_grip", "handle_hole", "pour_lip"),
    "knife": ("handle_center", "blade_mid", "blade_edge_mid"),
    "saw": ("handle_center", "blade_mid", "blade_edge_mid"),
    "handbag": ("handle_grip", "handle_hole"),
    "shoe": ("heel_grip", "sole_center", "toe_tip"),
    "cup": ("rim_center",),
    "mug_rack": ("prong_tip",),
    "food_block": ("top_center",),
    "shoe_rack": ("shelf_left", "shelf_right"),
}

# --------------------------------------------------------------------------------------------
# Tasks
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PoseRange:
    """Randomisation range of the manipulated object's initial pose on the table (paper, appendix)."""

    x_extent_m: float
    y_extent_m: float
    yaw_min_deg: float
    yaw_max_deg: float


@dataclass(frozen=True)
class TaskSpec:
    """Everything a per-task asset factory needs to know about one task."""

    name: str  #: as the user types it, e.g. "mug-hang"
    category: str  #: manipulated category
    goal_category: str
    affording_point: str  #: keypoint where the gripper grasps
    function_point: str  #: keypoint that acts on the goal object
    source_category: str  #: category of the source demonstration (differs for cross-category)
    source_affording_point: str
    source_function_point: str
    pose_range: PoseRange
    env_id: str  #: ManiSkill3 environment id
    #: Rotation (3x3, row-major) from the source category's canonical frame into the target's, for
    #: cross-category tasks whose canonical conventions differ: a teapot's handle is at -x and a mug's
    #: at +x (a half turn about z); a mug's handle is on its side and a handbag's on top (a quarter
    #: turn about y). The source mesh and its points are turned by it before they are matched.
    source_alignment: tuple[tuple[float, float, float], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    #: Key of the bundled source mesh when the task has its own, chosen by measurement on its own transfer
    #: (``benchmarks/source_selection.py``); None: the source category's designated one.
    source_key: str | None = None

    @property
    def source_mesh_key(self) -> str:
        """Partition key of the bundled mesh this task's source demonstration is recorded on."""
        return self.source_key or default_source_key(self.source_category)

    @property
    def key_prefix(self) -> str:
        """Asset-key prefix, e.g. ``mug_hang``."""
        return self.name.replace("-", "_")

    @property
    def source_task(self) -> str:
        """The task whose demonstration seeds this one: itself, or for a cross-category task the
        in-category task of the source category with the same goal (mug-pour -> teapot-pour)."""
        if self.source_category == self.category:
            return self.name
        return next(t.name for t in TASKS.values()
                    if t.category == self.source_category and t.goal_category == self.goal_category)


_TEAPOT_RANGE = PoseRange(0.20, 0.20, 0.0, 180.0)
_MUG_RANGE = PoseRange(0.10, 0.15, 0.0, 180.0)
_KNIFE_RANGE = PoseRange(0.20, 0.20, 0.0, 90.0)
_SHOE_RANGE = PoseRange(0.15, 0.25, 0.0, 120.0)

TASKS: Final[dict[str, TaskSpec]] = {
    t.name: t
    for t in (
        TaskSpec("teapot-pour", "teapot", "cup", "handle_grip", "spout_tip",
                 "teapot", "handle_grip", "spout_tip", _TEAPOT_RANGE, "AffordGen-TeapotPour-v1"),
        TaskSpec("mug-hang", "mug", "mug_rack", "handle_grip", "handle_hole",
                 "mug", "handle_grip", "handle_hole", _MUG_RANGE, "AffordGen-MugHang-v1"),
        TaskSpec("knife-cut", "knife", "food_block", "handle_center", "blade_edge_mid",
                 "knife", "handle_center", "blade_edge_mid", _KNIFE_RANGE, "AffordGen-KnifeCut-v1"),
        TaskSpec("shoe-organize", "shoe", "shoe_rack", "heel_grip", "sole_center",
                 "shoe", "heel_grip", "sole_center", _SHOE_RANGE, "AffordGen-ShoeOrganize-v1"),
        TaskSpec("mug-pour", "mug", "cup", "handle_grip", "pour_lip",
                 "teapot", "handle_grip", "spout_tip", _MUG_RANGE, "AffordGen-MugPour-v1",
                 source_alignment=((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0))),
        TaskSpec("handbag-hang", "handbag", "mug_rack", "handle_grip", "handle_hole",
                 "mug", "handle_grip", "handle_hole", _MUG_RANGE, "AffordGen-HandbagHang-v1",
                 source_alignment=((0.0, 0.0, -1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0))),
        TaskSpec("saw-cut", "saw", "food_block", "handle_center", "blade_edge_mid",
                 "knife", "handle_center", "blade_edge_mid", _KNIFE_RANGE, "AffordGen-SawCut-v1",
                 source_key="knife_001"),
    )
}

_IDENTITY_3X3: Final = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def category_alignment(source_category: str, target_category: str) -> tuple[tuple[float, float, float], ...] | None:
    """Rotation (3x3, row-major) from ``source_category``'s canonical frame into ``target_category``'s.

    The single source of these turns: read off ``TASKS`` (the ``source_alignment`` of the task that carries
    the one category onto the other), so correspondence, trajectories and the task source cannot disagree.
    A category onto itself is the identity; a pair that no task relates gives ``None`` (the caller has to
    search, as correspondence does over the axis rotations).
    """
    if source_category == target_category:
        return _IDENTITY_3X3
    found = {t.source_alignment for t in TASKS.values()
             if t.source_category == source_category and t.category == target_category}
    if not found:
        return None
    if len(found) > 1:
        raise ValueError(f"tasks disagree on the alignment of {source_category} onto {target_category}")
    return found.pop()


def category_alignment_4x4(source_category: str, target_category: str) -> np.ndarray | None:
    """``category_alignment`` as a 4x4 homogeneous transform (no translation: both frames share the origin)."""
    rotation = category_alignment(source_category, target_category)
    if rotation is None:
        return None
    matrix = np.eye(4)
    matrix[:3, :3] = np.asarray(rotation, dtype=float)
    return matrix


# --------------------------------------------------------------------------------------------
# Mesh files and partition keys
# --------------------------------------------------------------------------------------------

#: Mesh file extensions the library accepts (lower case, without the dot).
MESH_EXTENSIONS: Final = ("obj", "ply", "stl", "glb", "gltf", "off")
#: A mesh's sidecar sits beside it with the same stem and this suffix.
SIDECAR_SUFFIX: Final = ".json"

_SAFE_KEY = re.compile(r"^[a-z0-9_]+$")
_MAX_SLUG = 64


def slugify(text: str) -> str:
    """Reduce any text to the safe alphabet ``[a-z0-9_]`` (accents folded, the rest to ``_``)."""
    folded = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode("ascii").lower()
    slug = re.sub(r"[^a-z0-9]+", "_", folded).strip("_")
    return slug[:_MAX_SLUG] or "mesh"


def mesh_partition_key(relative_path: str) -> str:
    """Partition key of a mesh from its path relative to its category folder.

    ``mug_003.obj`` -> ``mug_003``; ``mug_003.ply`` -> ``mug_003-ply``; anything whose stem is not
    already in the safe alphabet, or that sits in a sub-folder, gets a slug plus ``-`` and eight
    hex digits of the path's hash. ``-`` never occurs in a slug, so two files never share a key.
    """
    path = PurePosixPath(relative_path)
    ext = path.suffix.lower().lstrip(".")
    stem = path.stem
    clean = path.parent == PurePosixPath(".") and bool(_SAFE_KEY.match(stem)) and len(stem) <= _MAX_SLUG
    key = stem if clean else slugify(str(path.with_suffix("")))
    if ext != "obj":
        key += f"-{ext}"
    if not clean:
        key += "-" + hashlib.sha256(relative_path.encode("utf-8")).hexdigest()[:8]
    return key


def mesh_output_key(mesh_file: Path, library: Path, category: str) -> str:
    """The key of a mesh file named on the command line, for its output folder.

    Inside ``<library>/<category>/`` it is the library's own partition key (the same folder name the
    pipeline uses); elsewhere the file name's key plus ``-`` and eight hex digits of its absolute path, so
    two different ``mug_000.obj`` from two folders never write into each other's results.
    """
    path = Path(mesh_file).resolve()
    folder = (Path(library) / category).resolve()
    if path.is_relative_to(folder):
        return mesh_partition_key(path.relative_to(folder).as_posix())
    return f"{mesh_partition_key(path.name)}-{hashlib.sha256(str(path).encode('utf-8')).hexdigest()[:8]}"


def partitions_def_name(category: str) -> str:
    """Name of the dynamic partitions definition of a category, e.g. ``meshes_mug``."""
    return f"meshes_{category}"


def mesh_split(partition_key: str, unseen_fraction: float = 0.3) -> str:
    """``"seen"`` or ``"unseen"``: a fixed function of the key, so adding meshes moves none."""
    bucket = int(hashlib.sha256(partition_key.encode("utf-8")).hexdigest()[:8], 16) / 0xFFFFFFFF
    return "unseen" if bucket < unseen_fraction else "seen"


# --------------------------------------------------------------------------------------------
# Bundled library layout
# --------------------------------------------------------------------------------------------

#: The bundled mesh library: ``data/meshes/<category>/<file>`` with sidecars beside the files.
BUNDLED_MESH_LIBRARY: Final = "data/meshes"


#: Bundled source meshes chosen by measurement rather than by name (``benchmarks/source_selection.py``): every
#: other mesh gets its points by correspondence from the source, so its shape bounds every later stage. From
#: ``teapot_000`` the spout tip landed on a mug's foot (39.5 % of the diagonal over the bundled mugs;
#: ``teapot_002``: 6.9 %, and 1.0 against 2.4 % on the other teapots); from ``knife_000`` the knife's own points
#: landed up to 7.4 % off on the other bundled knives (``knife_004``: 3.1 %). A category not listed keeps
#: ``<category>_000`` (the mug's was within the selection's margin of the best). A cross-category task can
#: have its own (``TaskSpec.source_key``): saw-cut's ``knife_001`` carries the blade edge 5.9 % off onto saws,
#: ``knife_004`` 12.4 %.
SOURCE_KEYS: Final = {"teapot": "teapot_002", "knife": "knife_004"}


def default_source_key(category: str) -> str:
    """Partition key of a category's designated source mesh in the bundled library (``mug_000``)."""
    return SOURCE_KEYS.get(category, f"{category}_000")


def source_keys(category: str) -> set[str]:
    """Every bundled mesh of ``category`` that some task records its source demonstration on."""
    keys = {t.source_mesh_key for t in TASKS.values() if t.source_category == category}
    return keys | {default_source_key(category)}


# --------------------------------------------------------------------------------------------
# Storage layout: large outputs are files under one root, laid out by stage and partition
# --------------------------------------------------------------------------------------------


def stage_dir(storage_root: Path | str, stage: str, scope: str, partition_key: str | None = None) -> Path:
    """``<root>/<stage>/<scope>[/<partition_key>]``; scope is a category or a task's key prefix.

    e.g. ``storage/canonical_meshes/mug/mug_003`` or ``storage/keypoint_correspondences/mug_hang/mug_003``.
    """
    path = Path(storage_root) / stage / scope
    return path / partition_key if partition_key is not None else path


# --------------------------------------------------------------------------------------------
# Training datasets: one recipe per static partition of ``<task>/dataset`` (and of policy, evaluation)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DatasetRecipe:
    """Which demonstrations a training set holds: ``meshes`` seen meshes x ``demos_per_mesh`` episodes each.

    ``method`` names where the demonstrations come from: ``affordgen`` (transferred keypoints on the
    library's seen meshes); the baselines (``demogen``: the source mesh alone at many poses; ``cpgen``:
    stretched copies of the source mesh) come through the same renderer, trainer and evaluator.
    """

    method: str
    meshes: int
    demos_per_mesh: int

    @property
    def key(self) -> str:
        """Partition key, e.g. ``affordgen_20x50``."""
        return f"{self.method}_{self.meshes}x{self.demos_per_mesh}"

    @property
    def demonstrations(self) -> int:
        return self.meshes * self.demos_per_mesh


#: The paper's #Mesh x #Demo grid at full scale, and a small grid that fits the 2-core CPU.
DATASET_RECIPES: Final = {
    r.key: r
    for r in (
        DatasetRecipe("affordgen", 3, 3),
        DatasetRecipe("affordgen", 4, 5),
        DatasetRecipe("affordgen", 20, 50),
        DatasetRecipe("affordgen", 50, 20),
        DatasetRecipe("affordgen", 100, 10),
        DatasetRecipe("affordgen", 1000, 1),
        # the baselines at the same budgets (the same number of demonstrations per grid; docs/baselines.md):
        # DemoGen-style, the source mesh alone at N poses; CPGen-style, N stretched copies at one pose each
        DatasetRecipe("demogen", 1, 9),
        DatasetRecipe("cpgen", 9, 1),
        DatasetRecipe("demogen", 1, 20),
        DatasetRecipe("cpgen", 20, 1),
        DatasetRecipe("demogen", 1, 1000),
        DatasetRecipe("cpgen", 1000, 1),
    )
}


# --------------------------------------------------------------------------------------------
# Evaluation seeds: disjoint from every generation seed
# --------------------------------------------------------------------------------------------

#: A user's evaluation seed ``S`` becomes the run seed ``EVALUATION_SEED_OFFSET + S``; generation refuses
#: any run seed at or above the offset (``check_generation_seed``), so no evaluation pose or episode seed
#: is ever drawn from a seed that generated training data. Evaluation's per-rollout seeds are then drawn
#: under their own tag ("evaluation", ...), never generation's ("poses"/"episode", ...).
EVALUATION_SEED_OFFSET: Final = 1 << 40


def evaluation_seed(user_seed: int) -> int:
    """The run seed of an evaluation the user asked for with ``user_seed`` (a non-negative int)."""
    if not 0 <= int(user_seed) < EVALUATION_SEED_OFFSET:
        raise ValueError(f"an evaluation seed must lie in [0, {EVALUATION_SEED_OFFSET}), not {user_seed}")
    return EVALUATION_SEED_OFFSET + int(user_seed)


def is_evaluation_seed(seed: int) -> bool:
    return int(seed) >= EVALUATION_SEED_OFFSET


def check_generation_seed(seed: int) -> None:
    """Raise ``ValueError`` for a generation run seed in the evaluation range."""
    if is_evaluation_seed(seed) or int(seed) < 0:
        raise ValueError(f"generation seeds lie in [0, {EVALUATION_SEED_OFFSET}): {seed} is reserved for evaluation")


# --------------------------------------------------------------------------------------------
# Baseline generation seeds: disjoint from AffordGen's and from evaluation's
# --------------------------------------------------------------------------------------------

#: A baseline's user seed ``S`` becomes the run seed ``BASELINE_SEED_OFFSETS[method] + S`` (``baseline_seed``):
#: DemoGen-style runs draw from [2**38, 2**39), CPGen-style from [2**39, 2**40), below the evaluation range
#: (``EVALUATION_SEED_OFFSET``) and above AffordGen's own generation seeds, which lie in [0, 2**38). The
#: DemoGen-style data replays the source mesh under its own partition key, so without the offset its poses
#: with seed 0 would be exactly AffordGen's poses of the source mesh's partition.
BASELINE_SEED_SPAN: Final = 1 << 38
BASELINE_SEED_OFFSETS: Final = {"demogen": 1 << 38, "cpgen": 2 << 38}


def baseline_seed(method: str, user_seed: int) -> int:
    """The run seed of a baseline's generation asked for with ``user_seed`` (a non-negative int)."""
    if method not in BASELINE_SEED_OFFSETS:
        raise ValueError(f"unknown baseline method {method!r} (expected one of {', '.join(BASELINE_SEED_OFFSETS)})")
    if not 0 <= int(user_seed) < BASELINE_SEED_SPAN:
        raise ValueError(f"a baseline seed must lie in [0, {BASELINE_SEED_SPAN}), not {user_seed}")
    return BASELINE_SEED_OFFSETS[method] + int(user_seed)
