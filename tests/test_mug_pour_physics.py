"""Why mug-pour's physical verdict fails where teapot-pour's passes: a mug must be tilted further.

The liquid model (``sim.vessel``) lets a vessel's spheres out as far as its lowest outlet sinks below the
liquid's surface (filled to ``fill_fraction`` of the outlet's height). A teapot's outlet is its spout's end,
far out from its axis: tilted 40 degrees it has let all of its liquid out. A mug's outlet is its rim, a
radius from its axis: at the ~44 degrees the teapot's replayed skill tilts it, its rim has sunk a tenth of
the liquid's depth below the surface and one or two spheres of eight leave -- and land in the cup: the aim
is right, the tilt too small. Held over the cup at 70 degrees, the mug pours most of its liquid into it.
"""

from __future__ import annotations

import numpy as np
import pytest

from affordgen_ops.sim.assets import fixture_asset
from affordgen_ops.sim.convex import DecompositionConfig
from affordgen_ops.sim.success import pour_direction
from affordgen_ops.sim.vessel import lowest_outlet, pour_tilt_deg, sunk_share, tilted_toward, vessel_geometry

FAST = DecompositionConfig(resolution=500, mcts_iterations=30, max_convex_hull=16)
#: the tilt the teapot source's skill reaches (measured: 43-45 degrees on range A's mugs)
SKILL_TILT_DEG = 44.0


def released_spheres(geometry, direction: np.ndarray, tilt_deg: float, count: int = 8) -> int:
    return int(np.ceil(sunk_share(geometry, tilted_toward(direction, tilt_deg)) * count - 1e-9))


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    d = tmp_path_factory.mktemp("pour_assets")
    return {cat: fixture_asset(cat, d, FAST) for cat in ("mug", "teapot")}


def test_a_mug_lets_its_liquid_out_at_a_larger_tilt_than_a_teapot(assets):
    import trimesh

    mug = vessel_geometry(trimesh.load(assets["mug"].mesh_path, force="mesh", process=False), "mug")
    pot = vessel_geometry(trimesh.load(assets["teapot"].mesh_path, force="mesh", process=False), "teapot")
    lip = pour_direction(assets["mug"].keypoint("pour_lip"))
    spout = pour_direction(assets["teapot"].keypoint("spout_tip"))
    assert released_spheres(pot, spout, SKILL_TILT_DEG) >= 6  # the teapot at its skill's tilt: most of it
    assert released_spheres(mug, lip, SKILL_TILT_DEG) <= 2  # the mug at the same tilt: a splash
    assert released_spheres(mug, lip, 70.0) >= 5
    # the tilt that empties each: the teapot's near its skill's, the mug's beyond a 70 degree cap
    assert pour_tilt_deg(pot, spout) < 50.0
    assert pour_tilt_deg(mug, lip, max_tilt_deg=70.0) == 70.0
    assert pour_tilt_deg(mug, lip, share=0.5) > SKILL_TILT_DEG + 10

@pytest.mark.sim
def test_a_mug_held_over_the_cup_pours_into_it_only_when_tilted_far_enough(assets):
    from mani_skill.utils.structs.pose import Pose

    from affordgen_ops.sim import make_env
    from affordgen_ops.sim.scene import to_sapien

    env = make_env("mug-pour", assets["mug"])
    try:
        u = env.unwrapped
        lip = pour_direction(assets["mug"].keypoint("pour_lip"))
        counts = {}
        for tilt in (SKILL_TILT_DEG, 70.0):
            env.reset(seed=0)
            m = tilted_toward(lip, tilt)
            outlet = lowest_outlet(u.liquid.geometry, m)
            m[:3, 3] = [*u.rim_center()[:2], u.cup.height + 0.06] - outlet  # the rim's low point 6 cm over the cup
            env.reset(seed=0, options={"object_pose": m})
            for _ in range(40):  # held there (a hand-built state), the spheres falling under PhysX
                u.objects[0].set_pose(Pose.create(to_sapien(m)))
                u.objects[0].set_linear_velocity(np.zeros(3))
                u.objects[0].set_angular_velocity(np.zeros(3))
                env.step(None)
            v = u.physical_verdict()
            counts[tilt] = (v.metrics["particles_released"], v.metrics["particles_in_cup"], v.success)
    finally:
        env.close()
    released, inside, success = counts[SKILL_TILT_DEG]
    assert 1 <= released <= 2 and inside == released and not success, counts  # aimed right, too little
    released, inside, success = counts[70.0]
    assert released >= 5 and inside >= 4 and success, counts



def _tilted_skill(peak_deg: float, steps: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """End-effector poses of a pour that tips the held object up to ``peak_deg`` about the world's y axis
    (toward +x) while its function point moves along a line; and the end effector-to-function-point."""
    from scipy.spatial.transform import Rotation

    ee_to_fun = np.eye(4)
    ee_to_fun[:3, 3] = [0.12, 0.0, 0.05]
    fun = np.tile(np.eye(4), (steps, 1, 1))
    fun[:, :3, :3] = Rotation.from_rotvec(np.radians(np.linspace(0, peak_deg, steps))[:, None] * [0, 1, 0]).as_matrix()
    fun[:, :3, 3] = np.linspace([0.0, 0.0, 0.3], [0.05, 0.0, 0.25], steps)
    return fun @ np.linalg.inv(ee_to_fun), ee_to_fun


def test_carrying_the_tilt_on_keeps_the_function_point_path():
    from affordgen_ops.trajectories.replay import carry_tilt_on

    ee, ee_to_fun = _tilted_skill(44.0)
    carried = carry_tilt_on(ee, ee_to_fun, np.array([1.0, 0.0, 0.0]), 70.0)
    before, after = ee @ ee_to_fun, carried @ ee_to_fun
    assert np.allclose(after[:, :3, 3], before[:, :3, 3], atol=1e-12)  # the lip's path over the cup is kept
    tilt = np.degrees(np.arccos(np.clip(after[:, 2, 2], -1, 1)))
    assert abs(tilt.max() - 70.0) < 1e-6 and np.all(np.diff(tilt) > 0)  # grows with the source's own tilt
    assert after[-1, 0, 2] > before[-1, 0, 2]  # tipped further the same way (the object's z toward +x)
    assert np.array_equal(carry_tilt_on(ee, ee_to_fun, np.array([1.0, 0.0, 0.0]), 30.0), ee)  # far enough already


@pytest.mark.sim
def test_generation_tilts_a_mug_on_until_it_pours_into_the_cup(tmp_path, recorded_source):
    """mug-pour through the generator, on a mug of the tuning range (generator seed 1000) with its true
    points: the teapot's replayed skill is carried on to the mug's emptying tilt and the cup fills."""
    import pandas as pd

    from affordgen_ops.sim.assets import generated_asset
    from affordgen_ops.trajectories.generate import generate_for_mesh

    asset = generated_asset("mug", 1000, tmp_path / "meshes")
    points = {k: asset.keypoint(k) for k in ("handle_grip", "pour_lip")}
    out = tmp_path / "trajectories.parquet"
    summary = generate_for_mesh("mug-pour", recorded_source("mug-pour"), asset.mesh_path, points, 2, 0, out,
                                mesh_name=asset.name)
    assert summary.successes >= 1, [(e.failure_reason, e.failure_detail) for e in summary.episodes]
    rows = pd.read_parquet(out)
    skill = rows[rows["segment"] == "skill"]
    quat = np.stack(skill["object_pose"].to_numpy())[:, 3:]  # w, x, y, z
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (quat[:, 1] ** 2 + quat[:, 2] ** 2), -1, 1)))
    assert tilt.max() > 60.0  # the teapot's own skill reaches 42-46 degrees
