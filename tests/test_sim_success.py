"""Success functions on hand-built states: states that must pass, and each way a state must fail."""

from __future__ import annotations

import numpy as np
import pytest

from affordgen_ops.sim.success import (
    CutState,
    HangState,
    OrganizeState,
    PourState,
    ShoeState,
    cut_success,
    hang_success,
    organize_success,
    pour_direction,
    pour_success,
    shoes_placed,
)


def pose(yaw_deg: float = 0.0, p=(0.0, 0.0, 0.0), pitch_axis=None, pitch_deg: float = 0.0) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    r = Rotation.from_euler("z", yaw_deg, degrees=True)
    if pitch_axis is not None:
        r = Rotation.from_rotvec(np.asarray(pitch_axis, float) / np.linalg.norm(pitch_axis) * np.radians(pitch_deg)) * r
    out = np.eye(4)
    out[:3, :3] = r.as_matrix()
    out[:3, 3] = p
    return out


# ------------------------------------------------------------------------------------------ pour
SPOUT = np.array([0.10, 0.0, 0.10])  # canonical: spout toward +x
RIM = np.array([0.0, 0.2, 0.085])


def pour_state(tilt_deg: float, spout_world: np.ndarray, held: bool = True, yaw_deg: float = 90.0) -> PourState:
    d = pose(yaw_deg)[:3, :3] @ pour_direction(SPOUT)
    m = pose(yaw_deg, pitch_axis=np.cross([0, 0, 1], d), pitch_deg=tilt_deg)
    m[:3, 3] = spout_world - m[:3, :3] @ SPOUT
    return PourState(m, SPOUT, pour_direction(SPOUT), RIM, 0.04, held)


def test_pour_passes_when_spout_over_cup_and_tilted():
    v = pour_success(pour_state(45.0, RIM + [0.01, 0.0, 0.05]))
    assert v.success, v
    assert v.metrics["tilt_deg"] == pytest.approx(45.0, abs=1e-6)


@pytest.mark.parametrize(
    ("tilt", "offset", "held", "failed"),
    [
        (10.0, (0.0, 0.0, 0.05), True, "tilted"),  # not tilted enough
        (-45.0, (0.0, 0.0, 0.05), True, "tilted"),  # tilted away from the spout
        (45.0, (0.08, 0.0, 0.05), True, "above_cup"),  # spout beside the cup
        (45.0, (0.0, 0.0, -0.02), True, "above_rim"),  # spout below the rim (inside the cup)
        (45.0, (0.0, 0.0, 0.30), True, "above_rim"),  # far above
        (45.0, (0.0, 0.0, 0.05), False, "held"),  # dropped
    ],
)
def test_pour_fails(tilt, offset, held, failed):
    v = pour_success(pour_state(tilt, RIM + np.array(offset), held))
    assert not v.success
    assert failed in v.failed()


def test_pour_direction_is_horizontal_toward_the_function_point():
    assert np.allclose(pour_direction(np.array([-0.05, 0.0, 0.08])), [-1.0, 0.0, 0.0])


# ------------------------------------------------------------------------------------------ hang
HOLE = np.array([0.03, 0.0, 0.04])  # canonical mug: handle toward +x, loop in the x-z plane
AXIS = np.array([0.0, 1.0, 0.0])
BASE, TIP = np.array([0.1, 0.2, 0.22]), np.array([-0.03, 0.2, 0.25])  # prong along -x


def hang_state(hole_world: np.ndarray, yaw_deg: float = 90.0, **kw) -> HangState:
    m = pose(yaw_deg)
    m[:3, 3] = hole_world - m[:3, :3] @ HOLE
    defaults = {
        "grasped": False,
        "touching_table": False,
        "touching_rack": True,
        "linear_speed": 0.0,
        "angular_speed": 0.0,
    }
    defaults.update(kw)
    return HangState(m, HOLE, AXIS, 0.022, BASE, TIP, **defaults)


def test_hang_passes_with_prong_through_the_hole():
    mid = (BASE + TIP) / 2
    v = hang_success(hang_state(mid - [0, 0, 0.012]))  # hole centre hangs a little below the prong
    assert v.success, v


@pytest.mark.parametrize(
    ("change", "failed"),
    [
        ({"yaw_deg": 0.0}, "threaded"),  # loop plane contains the prong: not threaded
        ({"offset": (0, 0, -0.05)}, "threaded"),  # prong passes above the loop
        ({"offset": (-0.2, 0, 0)}, "threaded"),  # beyond the prong's tip
        ({"grasped": True}, "released"),
        ({"touching_table": True}, "off_table"),
        ({"touching_rack": False}, "on_rack"),
        ({"linear_speed": 0.2}, "at_rest"),
    ],
)
def test_hang_fails(change, failed):
    mid = (BASE + TIP) / 2 - np.array([0, 0, 0.012]) + np.array(change.pop("offset", (0, 0, 0)))
    v = hang_success(hang_state(mid, **change))
    assert not v.success
    assert failed in v.failed()


# ------------------------------------------------------------------------------------------ cut
EDGE = np.array([0.05, -0.012, 0.01])  # canonical knife lying flat, edge toward -y
FOOD = pose(0.0, (0.0, 0.2, 0.0))
HALF = np.array([0.07, 0.035, 0.044])


def cut_state(rotation: np.ndarray, edge_world: np.ndarray, contact: bool = True) -> CutState:
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = edge_world - rotation @ EDGE
    return CutState(m, EDGE, np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]), FOOD, HALF, contact)


# knife's x -> world -y, y -> +z (edge down), z -> -x (blade normal along the food's long axis)
CUTTING = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def test_cut_passes_with_edge_down_across_the_food():
    v = cut_success(cut_state(CUTTING, np.array([0.01, 0.2, 0.044])))
    assert v.success, v


def test_cut_fails_lying_flat_on_the_food():
    v = cut_success(cut_state(np.eye(3), np.array([0.0, 0.2, 0.046])))
    assert {"edge_down", "perpendicular"} <= set(v.failed())


@pytest.mark.parametrize(
    ("rotation", "edge", "contact", "failed"),
    [
        (CUTTING, (0.0, 0.2, 0.044), False, "contact"),
        (CUTTING, (0.2, 0.2, 0.044), True, "edge_on_food"),  # beside the block
        (CUTTING, (0.0, 0.2, 0.10), True, "edge_on_food"),  # above it
        (pose(90)[:3, :3] @ CUTTING, (0.0, 0.2, 0.044), True, "perpendicular"),  # blade along the block
    ],
)
def test_cut_fails(rotation, edge, contact, failed):
    v = cut_success(cut_state(rotation, np.array(edge), contact))
    assert not v.success
    assert failed in v.failed()


# ------------------------------------------------------------------------------------------ organize
SOLE = np.array([0.0, 0.0, 0.0])
SHELF = pose(0.0, (0.0, 0.3, 0.05))


def organize(poses, grasped=(False, False), speeds=(0.0, 0.0)) -> OrganizeState:
    shoes = tuple(ShoeState(p, g, s) for p, g, s in zip(poses, grasped, speeds, strict=True))
    return OrganizeState(shoes, SOLE, np.array([1.0, 0.0, 0.0]), SHELF, np.array([0.26, 0.14]))


def test_organize_passes_with_both_shoes_on_the_shelf_aligned():
    v = organize_success(organize([pose(90, (-0.12, 0.3, 0.05)), pose(95, (0.12, 0.3, 0.05))]))
    assert v.success, v
    assert shoes_placed(v) == 2


@pytest.mark.parametrize(
    ("poses", "grasped", "failed", "placed"),
    [
        ([pose(90, (-0.12, 0.3, 0.05)), pose(90, (0.12, -0.2, 0.0))], (False, False), "shoe1_on_shelf", 1),
        ([pose(90, (-0.12, 0.3, 0.05)), pose(-90, (0.12, 0.3, 0.05))], (False, False), "same_orientation", 2),
        (
            [pose(90, (-0.12, 0.3, 0.05)), pose(90, (0.12, 0.3, 0.05), [1, 0, 0], 80)],
            (False, False),
            "shoe1_upright",
            1,
        ),
        ([pose(90, (-0.12, 0.3, 0.05)), pose(90, (0.12, 0.3, 0.05))], (False, True), "shoe1_released", 1),
    ],
)
def test_organize_fails(poses, grasped, failed, placed):
    v = organize_success(organize(poses, grasped))
    assert not v.success
    assert failed in v.failed()
    assert shoes_placed(v) == placed
