"""Task success from simulator state, as plain functions of plain values (paper, appendix "Task Description").

Each environment gathers the state these functions need (poses as 4x4 matrices, keypoints in the
object's canonical frame, contact flags and speeds) and calls them in ``evaluate``; the unit tests call
them on hand-built states. Each returns a ``Verdict``: the overall ``success`` and the named checks and
measurements behind it, so a failure says which condition failed.

- pour (teapot-pour, mug-pour): the function point (spout tip, pour lip) above the cup's opening,
  the object tilted toward it by more than a threshold, still held;
- hang (mug-hang, handbag-hang): the rack's prong through the handle's hole, the object released,
  off the table, resting on the rack, at rest;
- cut (knife-cut, saw-cut): the blade's edge in contact with the food at its top, pointing down,
  the blade's plane across the food's long axis;
- organize (shoe-organize): both shoes resting on the rack's shelf, upright, released, pointing the
  same way.

Those are the keypoint verdicts: they read the mesh's keypoints, which on a new mesh are the transferred
points its trajectory was planned from, so a wrong transfer can pass itself. The physical verdicts
(``physical_*``, the second half of this module) decide success instead: a hang supported by the rack alone;
a vessel's liquid (``sim.vessel``) landing in the cup; the blade's edge found on the mesh (``sim.blade``)
across the food; the shoes on the shelf, upright, aligned. The environments report both
(``AffordGenEnv.verdicts``); generation and evaluation succeed by the physical one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Verdict:
    success: bool
    checks: dict[str, bool] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)

    def failed(self) -> list[str]:
        return [k for k, v in self.checks.items() if not v]


def _verdict(checks: dict[str, bool], metrics: dict[str, float]) -> Verdict:
    checks = {k: bool(v) for k, v in checks.items()}
    return Verdict(all(checks.values()), checks, {k: float(v) for k, v in metrics.items()})


def apply(pose: np.ndarray, point: np.ndarray) -> np.ndarray:
    """A point of the object's frame in the world, for a 4x4 object pose."""
    return np.asarray(pose)[:3, :3] @ np.asarray(point, dtype=float) + np.asarray(pose)[:3, 3]


def angle_between(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors, radians."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cos = np.dot(a, b) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


# --------------------------------------------------------------------------------------------
# Pouring
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PourCriteria:
    tilt_threshold_deg: float = 30.0  #: the pour direction must dip below horizontal by at least this
    max_height_above_rim_m: float = 0.15  #: the function point at most this far above the rim
    rim_margin_m: float = 0.0  #: allowed horizontal overshoot beyond the rim radius
    require_held: bool = True


@dataclass(frozen=True)
class PourState:
    object_pose: np.ndarray  #: 4x4, world
    function_point: np.ndarray  #: canonical frame (spout tip, pour lip)
    pour_direction: np.ndarray  #: canonical frame, horizontal: from the object's axis toward the function point
    rim_center: np.ndarray  #: world, centre of the cup's opening
    rim_radius: float
    held: bool


def pour_direction(function_point: np.ndarray) -> np.ndarray:
    """The canonical horizontal direction from the object's vertical axis toward its function point."""
    d = np.array([function_point[0], function_point[1], 0.0], dtype=float)
    n = np.linalg.norm(d)
    return d / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])


def pour_success(state: PourState, criteria: PourCriteria = PourCriteria()) -> Verdict:
    tip = apply(state.object_pose, state.function_point)
    horizontal = float(np.linalg.norm(tip[:2] - np.asarray(state.rim_center)[:2]))
    height = float(tip[2] - state.rim_center[2])
    direction = np.asarray(state.object_pose)[:3, :3] @ np.asarray(state.pour_direction, dtype=float)
    tilt = float(np.degrees(np.arcsin(np.clip(-direction[2] / max(np.linalg.norm(direction), 1e-12), -1, 1))))
    checks = {
        "above_cup": horizontal <= state.rim_radius + criteria.rim_margin_m,
        "above_rim": 0.0 <= height <= criteria.max_height_above_rim_m,
        "tilted": tilt >= criteria.tilt_threshold_deg,
        "held": state.held or not criteria.require_held,
    }
    return _verdict(checks, {"horizontal_offset_m": horizontal, "height_above_rim_m": height, "tilt_deg": tilt})


# --------------------------------------------------------------------------------------------
# Hanging
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HangCriteria:
    max_speed_m_s: float = 0.03  #: "stays hanging": the object at rest
    max_angular_speed_rad_s: float = 0.5


@dataclass(frozen=True)
class HangState:
    object_pose: np.ndarray  #: 4x4, world
    hole_point: np.ndarray  #: canonical frame: centre of the handle's opening (the function point)
    hole_axis: np.ndarray  #: canonical frame: normal of the plane the handle loop lies in
    hole_radius: float  #: how far from the hole point the prong may pass and still be inside the loop
    prong_base: np.ndarray  #: world, where the prong leaves the post
    prong_tip: np.ndarray  #: world
    grasped: bool
    touching_table: bool
    touching_rack: bool
    linear_speed: float
    angular_speed: float


def hole_radius_from_keypoints(hole_point: np.ndarray, grip_point: np.ndarray, fraction: float = 0.8) -> float:
    """A loop's free radius estimated from its keypoints: the grip lies on the loop's far side."""
    return fraction * float(np.linalg.norm(np.asarray(grip_point) - np.asarray(hole_point)))


def prong_through_loop(state: HangState) -> tuple[bool, float, float]:
    """Whether the prong segment crosses the loop's plane inside the loop: (threaded, distance, segment param)."""
    rot = np.asarray(state.object_pose)[:3, :3]
    hole = apply(state.object_pose, state.hole_point)
    axis = rot @ np.asarray(state.hole_axis, dtype=float)
    base = np.asarray(state.prong_base, dtype=float)
    seg = np.asarray(state.prong_tip, dtype=float) - base
    denom = float(np.dot(axis, seg))
    if abs(denom) < 1e-9 * max(np.linalg.norm(seg), 1e-9):  # prong lies in the loop's plane: not threaded
        return False, float("inf"), float("nan")
    s = float(np.dot(axis, hole - base) / denom)
    crossing = base + s * seg
    distance = float(np.linalg.norm(crossing - hole))
    return (0.0 <= s <= 1.0 and distance <= state.hole_radius), distance, s


def hang_success(state: HangState, criteria: HangCriteria = HangCriteria()) -> Verdict:
    threaded, distance, s = prong_through_loop(state)
    checks = {
        "threaded": threaded,
        "released": not state.grasped,
        "off_table": not state.touching_table,
        "on_rack": state.touching_rack,
        "at_rest": state.linear_speed <= criteria.max_speed_m_s
        and state.angular_speed <= criteria.max_angular_speed_rad_s,
    }
    return _verdict(checks, {"prong_to_hole_m": distance, "prong_param": s, "speed_m_s": state.linear_speed})


# --------------------------------------------------------------------------------------------
# Cutting
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CutCriteria:
    max_edge_tilt_deg: float = 30.0  #: the edge direction within this of straight down
    max_cross_angle_deg: float = 30.0  #: the blade's normal within this of the food's long axis
    top_tolerance_m: float = 0.02  #: edge point within this of the food's top face
    footprint_margin_m: float = 0.005


@dataclass(frozen=True)
class CutState:
    object_pose: np.ndarray  #: 4x4, world
    edge_point: np.ndarray  #: canonical frame: blade edge at mid-length (the function point)
    edge_direction: np.ndarray  #: canonical frame: from the blade toward its edge (-y for knife and saw)
    blade_normal: np.ndarray  #: canonical frame: normal of the blade's plane (z for a tool lying flat)
    food_pose: np.ndarray  #: 4x4, world; the food's frame at its footprint centre on the table
    food_half_size: np.ndarray  #: half extents along the food's x, y; [2] the height of its top face above its frame
    in_contact: bool  #: PhysX reports contact force between tool and food


def cut_success(state: CutState, criteria: CutCriteria = CutCriteria()) -> Verdict:
    rot = np.asarray(state.object_pose)[:3, :3]
    edge = apply(state.object_pose, state.edge_point)
    food = np.asarray(state.food_pose, dtype=float)
    local = food[:3, :3].T @ (edge - food[:3, 3])
    hx, hy, height = (float(v) for v in state.food_half_size)
    edge_dir = rot @ np.asarray(state.edge_direction, dtype=float)
    normal = rot @ np.asarray(state.blade_normal, dtype=float)
    edge_tilt = np.degrees(angle_between(edge_dir, -Z))
    cross = np.degrees(angle_between(normal, food[:3, 0]))
    cross = min(cross, 180.0 - cross)
    m = criteria.footprint_margin_m
    checks = {
        "contact": state.in_contact,
        "edge_on_food": abs(local[0]) <= hx + m
        and abs(local[1]) <= hy + m
        and abs(local[2] - height) <= criteria.top_tolerance_m,
        "edge_down": edge_tilt <= criteria.max_edge_tilt_deg,
        "perpendicular": cross <= criteria.max_cross_angle_deg,
    }
    return _verdict(
        checks, {"edge_height_above_top_m": local[2] - height, "edge_tilt_deg": edge_tilt, "cross_angle_deg": cross}
    )


# --------------------------------------------------------------------------------------------
# Shoe organizing
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OrganizeCriteria:
    max_tilt_deg: float = 25.0  #: each shoe upright within this
    max_relative_yaw_deg: float = 25.0  #: the two shoes' toe directions within this of each other
    height_tolerance_m: float = 0.03
    max_speed_m_s: float = 0.05


@dataclass(frozen=True)
class ShoeState:
    pose: np.ndarray  #: 4x4, world
    grasped: bool
    speed: float


@dataclass(frozen=True)
class OrganizeState:
    shoes: tuple[ShoeState, ...]
    sole_point: np.ndarray  #: canonical frame (sole_center)
    toe_direction: np.ndarray  #: canonical frame (+x)
    shelf_pose: np.ndarray  #: 4x4 world: the shelf's top face centre, x along the rack
    shelf_half_size: np.ndarray  #: half extents (x, y) of the shelf's top face


def organize_success(state: OrganizeState, criteria: OrganizeCriteria = OrganizeCriteria()) -> Verdict:
    shelf = np.asarray(state.shelf_pose, dtype=float)
    checks: dict[str, bool] = {}
    metrics: dict[str, float] = {}
    toes = []
    for i, shoe in enumerate(state.shoes):
        sole = apply(shoe.pose, state.sole_point)
        local = shelf[:3, :3].T @ (sole - shelf[:3, 3])
        up = np.asarray(shoe.pose)[:3, :3] @ Z
        tilt = np.degrees(angle_between(up, Z))
        toe = np.asarray(shoe.pose)[:3, :3] @ np.asarray(state.toe_direction, dtype=float)
        toes.append(toe)
        checks[f"shoe{i}_on_shelf"] = (
            abs(local[0]) <= state.shelf_half_size[0]
            and abs(local[1]) <= state.shelf_half_size[1]
            and abs(local[2]) <= criteria.height_tolerance_m
        )
        checks[f"shoe{i}_upright"] = tilt <= criteria.max_tilt_deg
        checks[f"shoe{i}_released"] = not shoe.grasped and shoe.speed <= criteria.max_speed_m_s
        metrics[f"shoe{i}_tilt_deg"] = tilt
        metrics[f"shoe{i}_height_m"] = local[2]
    flat = [np.array([t[0], t[1], 0.0]) for t in toes]
    relative = np.degrees(angle_between(flat[0], flat[1])) if len(flat) == 2 else 0.0
    checks["same_orientation"] = relative <= criteria.max_relative_yaw_deg
    metrics["relative_yaw_deg"] = relative
    return _verdict(checks, metrics)


def shoes_placed(verdict: Verdict) -> int:
    """How many shoes are on the shelf, upright and released (the paper counts placed shoes)."""
    return sum(
        verdict.checks.get(f"shoe{i}_on_shelf", False)
        and verdict.checks.get(f"shoe{i}_upright", False)
        and verdict.checks.get(f"shoe{i}_released", False)
        for i in range(2)
    )


# ============================================================================================
# Physical verdicts: what the physics did, without the keypoints a trajectory was planned from
# ============================================================================================
#
# A trajectory planned from transferred keypoints and graded by the same keypoints can pass itself when
# the transfer is wrong. The functions below read only simulator state (contacts, speeds, poses) and
# geometry found on the canonical mesh (``sim.vessel``, ``sim.blade``), never a keypoint. The keypoint
# verdicts above stay, recorded beside these; the physical one is the task's success.


@dataclass(frozen=True)
class PhysicalHangCriteria:
    max_speed_m_s: float = 0.03  #: at rest
    max_angular_speed_rad_s: float = 0.5
    min_clearance_m: float = 0.01  #: the object's lowest point at least this far above the table top


@dataclass(frozen=True)
class PhysicalHangState:
    grasped: bool
    touching_table: bool
    touching_rack: bool
    touching_robot: bool  #: any link of the robot, the fingers included
    lowest_z: float  #: world height of the object's lowest point (its collision shapes' bounds)
    linear_speed: float
    angular_speed: float
    #: world height of the highest surface the object could stand on instead of hanging: the table (0) or
    #: the top of the rack's base plate. A mug lying on a 12 mm base plate touches the rack alone, 12 mm
    #: above the table, at rest: without this it would pass as hanging.
    floor_z: float = 0.0


def physical_hang_success(state: PhysicalHangState, criteria: PhysicalHangCriteria = PhysicalHangCriteria()) -> Verdict:
    """Hanging by physics: released, touching the rack and nothing else, off the table and off the rack's
    base (``floor_z``), at rest."""
    checks = {
        "released": not state.grasped,
        "on_rack": state.touching_rack,
        "rack_alone": not state.touching_robot and not state.touching_table,
        "off_table": state.lowest_z >= state.floor_z + criteria.min_clearance_m and not state.touching_table,
        "at_rest": state.linear_speed <= criteria.max_speed_m_s
        and state.angular_speed <= criteria.max_angular_speed_rad_s,
    }
    return _verdict(checks, {"lowest_z_m": state.lowest_z, "speed_m_s": state.linear_speed,
                             "angular_speed_rad_s": state.angular_speed})


@dataclass(frozen=True)
class PhysicalPourCriteria:
    min_fraction_in_cup: float = 0.5  #: at least this share of the spheres inside the cup


@dataclass(frozen=True)
class PhysicalPourState:
    particles: np.ndarray  #: (R, 3) world positions of the spheres that have left the vessel
    total: int  #: how many spheres the vessel held
    cup_pose: np.ndarray  #: 4x4 world, the cup's base centre
    cup_inner_radius: float
    cup_height: float


def particles_in_cup(particles: np.ndarray, cup_pose: np.ndarray, inner_radius: float, height: float) -> np.ndarray:
    """Which spheres lie inside the cup's cylinder (below its rim, within its inner wall)."""
    cup = np.asarray(cup_pose, dtype=float)
    local = (np.asarray(particles, dtype=float).reshape(-1, 3) - cup[:3, 3]) @ cup[:3, :3]
    radial = np.linalg.norm(local[:, :2], axis=1)
    return (radial <= inner_radius) & (local[:, 2] >= 0.0) & (local[:, 2] <= height)


def physical_pour_success(state: PhysicalPourState, criteria: PhysicalPourCriteria = PhysicalPourCriteria()) -> Verdict:
    """Pouring by physics: enough of the liquid's spheres have landed inside the cup."""
    total = state.total
    released = len(state.particles)
    inside = int(particles_in_cup(state.particles, state.cup_pose, state.cup_inner_radius, state.cup_height).sum()) \
        if released else 0
    checks = {
        "poured": released > 0,
        "liquid_in_cup": total > 0 and inside >= criteria.min_fraction_in_cup * total,
    }
    return _verdict(checks, {"particles_in_cup": inside, "particles_released": released,
                             "particles": total})


@dataclass(frozen=True)
class PhysicalCutCriteria:
    max_edge_tilt_deg: float = 30.0
    max_cross_angle_deg: float = 30.0
    top_tolerance_m: float = 0.01  #: an edge point within this of the food's top face (or below it) touches it
    footprint_margin_m: float = 0.005
    min_across_fraction: float = 0.3  #: the touching part of the edge spans this share of the food's width


@dataclass(frozen=True)
class PhysicalCutState:
    object_pose: np.ndarray  #: 4x4 world
    edge_points: np.ndarray  #: (M, 3) canonical: the blade's cutting edge found on the mesh (``sim.blade``)
    edge_direction: np.ndarray  #: canonical: from the blade toward its edge (the category's convention)
    blade_normal: np.ndarray  #: canonical
    food_pose: np.ndarray  #: 4x4 world, footprint centre on the table; x the food's long axis
    food_half_size: np.ndarray  #: half extents x, y; [2] the height of its top face
    in_contact: bool


def physical_cut_success(state: PhysicalCutState, criteria: PhysicalCutCriteria = PhysicalCutCriteria()) -> Verdict:
    """Cutting by physics: the blade touches the food, and the part of its geometric edge on the food's top
    face spans the food across, edge down, blade across the food's long axis."""
    pose = np.asarray(state.object_pose, dtype=float)
    rot = pose[:3, :3]
    food = np.asarray(state.food_pose, dtype=float)
    world = np.asarray(state.edge_points, dtype=float).reshape(-1, 3) @ rot.T + pose[:3, 3]
    local = (world - food[:3, 3]) @ food[:3, :3]
    hx, hy, height = (float(v) for v in state.food_half_size)
    m = criteria.footprint_margin_m
    on_top = (np.abs(local[:, 0]) <= hx + m) & (np.abs(local[:, 1]) <= hy + m) & \
        (np.abs(local[:, 2] - height) <= criteria.top_tolerance_m)
    across = float(np.ptp(local[on_top, 1])) if on_top.sum() > 1 else 0.0
    edge_tilt = np.degrees(angle_between(rot @ np.asarray(state.edge_direction, dtype=float), -Z))
    cross = np.degrees(angle_between(rot @ np.asarray(state.blade_normal, dtype=float), food[:3, 0]))
    cross = min(cross, 180.0 - cross)
    checks = {
        "contact": state.in_contact,
        "edge_on_food": bool(on_top.any()),
        "edge_across_food": across >= criteria.min_across_fraction * 2 * hy,
        "edge_down": edge_tilt <= criteria.max_edge_tilt_deg,
        "perpendicular": cross <= criteria.max_cross_angle_deg,
    }
    lowest = float(local[:, 2].min() - height) if len(local) else float("nan")
    return _verdict(checks, {"edge_lowest_above_top_m": lowest, "edge_across_m": across,
                             "edge_tilt_deg": edge_tilt, "cross_angle_deg": cross})


@dataclass(frozen=True)
class PhysicalShoeState:
    pose: np.ndarray  #: 4x4 world
    grasped: bool
    speed: float
    touching_rack: bool
    touching_table: bool


@dataclass(frozen=True)
class PhysicalOrganizeState:
    shoes: tuple[PhysicalShoeState, ...]
    toe_direction: np.ndarray  #: canonical (+x, the category's convention)
    shelf_pose: np.ndarray  #: 4x4 world: the shelf's top face centre
    shelf_half_size: np.ndarray


def physical_organize_success(state: PhysicalOrganizeState,
                              criteria: OrganizeCriteria = OrganizeCriteria()) -> Verdict:
    """Shoe organizing by physics: each shoe resting on the shelf (touching the rack, not the table, its
    footprint's centre -- the canonical origin, a fact of the mesh's frame -- over the shelf's top face),
    upright, released and at rest; both pointing the same way."""
    shelf = np.asarray(state.shelf_pose, dtype=float)
    checks: dict[str, bool] = {}
    metrics: dict[str, float] = {}
    flat = []
    for i, shoe in enumerate(state.shoes):
        m = np.asarray(shoe.pose, dtype=float)
        local = shelf[:3, :3].T @ (m[:3, 3] - shelf[:3, 3])
        tilt = np.degrees(angle_between(m[:3, :3] @ Z, Z))
        toe = m[:3, :3] @ np.asarray(state.toe_direction, dtype=float)
        flat.append(np.array([toe[0], toe[1], 0.0]))
        checks[f"shoe{i}_on_shelf"] = (
            shoe.touching_rack and not shoe.touching_table
            and abs(local[0]) <= state.shelf_half_size[0] and abs(local[1]) <= state.shelf_half_size[1]
            and abs(local[2]) <= criteria.height_tolerance_m
        )
        checks[f"shoe{i}_upright"] = tilt <= criteria.max_tilt_deg
        checks[f"shoe{i}_released"] = not shoe.grasped and shoe.speed <= criteria.max_speed_m_s
        metrics[f"shoe{i}_tilt_deg"] = tilt
        metrics[f"shoe{i}_height_m"] = local[2]
    relative = np.degrees(angle_between(flat[0], flat[1])) if len(flat) == 2 else 0.0
    checks["same_orientation"] = relative <= criteria.max_relative_yaw_deg
    metrics["relative_yaw_deg"] = relative
    return _verdict(checks, metrics)
