"""A vessel's liquid as a handful of small spheres, for the physical pour check (no keypoint).

Where the liquid sits and where it leaves are found on the canonical mesh, by the category's convention
(``conventions.CANONICAL_DIRECTION``), never from the transferred spout or lip:

- the outlets: a teapot's spout end (the surface within ``OUTLET_BAND_M`` of the mesh's +x extreme), a
  mug's rim (the surface within the band of its top);
- the liquid's surface: a point on the vessel's vertical axis through its centre of mass, at
  ``fill_fraction`` of the lowest outlet's height (an upright vessel spills nothing); the liquid's depth is
  that height above the vessel's base.

The spheres start inside the vessel (below the liquid's surface on its axis) and ride with it, colliding
with nothing: the generated teapots are solid (a closed body) and collision hulls fill any vessel's
interior, so the liquid inside is a model, not PhysX. What is PhysX is where it goes: whenever the vessel
is tilted so far that its lowest outlet lies below the liquid's surface, spheres leave from that outlet
with the outlet's velocity and fall, colliding with the cup only (``LIQUID_GROUPS``): as many as the share
of the liquid's depth the outlet has sunk below its surface (all once it is a full depth below), at most
one a control step. The pour succeeds when enough of them lie inside the cup
(``success.physical_pour_success``). How far a vessel must tilt to let its liquid out (``pour_tilt_deg``)
is a fact of its shape: a mug, whose outlet is its rim, must tilt much further than a teapot.
The spheres have no visual shape, so the camera never sees them: the policy's observations are those of
training.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

#: Collision groups (SAPIEN: two shapes collide when ``a[0] & b[1] or b[0] & a[1]``): the spheres' bits
#: meet only a goal shape given ``LIQUID_BIT`` in its group 0 (the cup), never the default (1, 1) of the
#: robot, the table, the vessel or each other.
LIQUID_BIT = 1 << 5
LIQUID_GROUPS = [1 << 4, LIQUID_BIT, 0, 0]
OUTLET_BAND_M = 0.006

#: Below this world height a missed sphere is stopped (it fell past the table, which it does not meet).
FLOOR_Z_M = -0.05


@dataclass(frozen=True)
class LiquidSpec:
    count: int = 8
    radius_m: float = 0.004
    mass_kg: float = 0.001  #: light: the grasp does not feel the liquid
    fill_fraction: float = 0.6  #: the liquid's surface at this share of the lowest outlet's height, upright


@dataclass(frozen=True)
class VesselGeometry:
    """What the liquid model needs of a vessel, in its canonical frame."""

    outlets: np.ndarray  #: (M, 3) candidate points the liquid leaves from
    surface_point: np.ndarray  #: (3,) on the liquid's surface, upright
    depth: float  #: the liquid's depth upright (its surface's height above the base)
    spawn: np.ndarray  #: (K, 3) the spheres' starting points, inside the vessel


def vessel_geometry(mesh, category: str, spec: LiquidSpec = LiquidSpec()) -> VesselGeometry:
    """The outlets, liquid surface and sphere starts of a canonical teapot or mug mesh."""
    points = np.asarray(mesh.sample(8000, seed=0))
    if category == "teapot":
        outlets = points[points[:, 0] >= points[:, 0].max() - OUTLET_BAND_M]
    elif category == "mug":
        outlets = points[points[:, 2] >= points[:, 2].max() - OUTLET_BAND_M]
    else:
        raise ValueError(f"no pouring outlet convention for a {category}")
    center = np.asarray(mesh.center_mass if mesh.is_watertight else mesh.centroid, dtype=float)
    level = max(spec.fill_fraction * float(outlets[:, 2].min()), 1e-3)
    surface = np.array([center[0], center[1], level])
    angles = np.linspace(0.0, 2 * np.pi, spec.count, endpoint=False)
    ring = 0.01 * np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    spawn = np.array([center[0], center[1], 0.5 * level]) + ring
    return VesselGeometry(outlets, surface, level, spawn)


@lru_cache(maxsize=64)
def vessel_geometry_of_file(mesh_path: str, category: str, mtime_ns: int, spec: LiquidSpec = LiquidSpec()):
    """``vessel_geometry`` of a mesh file, cached per file version."""
    import trimesh

    return vessel_geometry(trimesh.load(Path(mesh_path), force="mesh", process=False), category, spec)


def lowest_outlet(geometry: VesselGeometry, pose: np.ndarray) -> np.ndarray:
    """The outlet lowest in the world at the vessel's 4x4 ``pose`` (world coordinates)."""
    world = geometry.outlets @ np.asarray(pose)[:3, :3].T + np.asarray(pose)[:3, 3]
    return world[np.argmin(world[:, 2])]


def sunk_share(geometry: VesselGeometry, pose: np.ndarray) -> float:
    """How far the lowest outlet lies below the liquid's surface, as a share of the liquid's depth (0..1)."""
    m = np.asarray(pose, dtype=float)
    surface = m[:3, :3] @ geometry.surface_point + m[:3, 3]
    return float(np.clip((surface[2] - lowest_outlet(geometry, m)[2]) / geometry.depth, 0.0, 1.0))


def spilling(geometry: VesselGeometry, pose: np.ndarray) -> bool:
    """Whether the lowest outlet lies below the liquid's surface: the liquid runs out."""
    return sunk_share(geometry, pose) > 0.0


def tilted_toward(direction: np.ndarray, tilt_deg: float) -> np.ndarray:
    """4x4 rotation tilting the canonical horizontal ``direction`` down by ``tilt_deg`` (about z x direction)."""
    from scipy.spatial.transform import Rotation

    axis = np.cross([0.0, 0.0, 1.0], np.asarray(direction, dtype=float))
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(np.radians(tilt_deg) * axis / np.linalg.norm(axis)).as_matrix()
    return m


def pour_tilt_deg(geometry: VesselGeometry, direction: np.ndarray, share: float = 1.0,
                  max_tilt_deg: float = 90.0, step_deg: float = 0.5) -> float:
    """The least tilt toward ``direction`` at which the lowest outlet has sunk ``share`` of the liquid's depth
    below its surface (``sunk_share``: that share of the spheres let out), else ``max_tilt_deg``.

    Why: how far a vessel must tilt to pour is a fact of its shape. A teapot's spout end lies far out from its
    axis and lets everything out by 35-48 degrees; a mug's rim lies a radius out and lets out one to three
    spheres of eight at the 42-46 degrees a teapot's skill reaches, half only past 60-65 (all only at 90,
    where its rim has sunk a radius, if that is the liquid's depth). A skill replayed from another vessel must
    reach this tilt, not the source's angle, to pour.
    """
    for tilt in np.arange(0.0, max_tilt_deg + 1e-9, step_deg):
        if sunk_share(geometry, tilted_toward(direction, float(tilt))) >= share - 1e-9:
            return float(tilt)
    return float(max_tilt_deg)


class Liquid:
    """The spheres of one episode: built with the scene, parked in the vessel, released as it spills."""

    def __init__(self, scene, spec: LiquidSpec = LiquidSpec()) -> None:
        import sapien
        import sapien.physx as physx

        self.spec = spec
        self.actors = []
        material = physx.PhysxMaterial(0.5, 0.5, 0.0)
        for k in range(spec.count):
            builder = scene.create_actor_builder()
            builder.collision_groups = list(LIQUID_GROUPS)
            builder.add_sphere_collision(radius=spec.radius_m, material=material)
            builder.initial_pose = sapien.Pose(p=[0.0, 0.0, 2.0 + 0.02 * k])
            actor = builder.build(name=f"liquid_{k}")
            body = actor._objs[0].find_component_by_type(physx.PhysxRigidDynamicComponent)
            body.mass = spec.mass_kg
            self.actors.append(actor)
        self.bodies = [a._objs[0].find_component_by_type(physx.PhysxRigidDynamicComponent) for a in self.actors]
        self.geometry: VesselGeometry | None = None
        self.released = 0
        self.stopped: set[int] = set()

    def reset(self, geometry: VesselGeometry, vessel_pose: np.ndarray) -> None:
        """Every sphere back at its start inside the vessel, at rest, riding with it."""
        self.geometry = geometry
        self.released = 0
        self.stopped = set()
        for body in self.bodies:
            body.disable_gravity = True
        self.follow(vessel_pose)

    def follow(self, vessel_pose: np.ndarray) -> None:
        """Put the spheres not yet released where they ride in the vessel."""
        import sapien

        m = np.asarray(vessel_pose, dtype=float)
        for k in range(self.released, len(self.bodies)):
            p = m[:3, :3] @ self.geometry.spawn[k] + m[:3, 3]
            self.bodies[k].entity.pose = sapien.Pose(p=p.astype(np.float32))
            self.bodies[k].set_linear_velocity(np.zeros(3, dtype=np.float32))
            self.bodies[k].set_angular_velocity(np.zeros(3, dtype=np.float32))

    def step(self, vessel_pose: np.ndarray, vessel_body) -> None:
        """One control step: release the next sphere if the vessel spills, park the rest, stop the fallen.
        ``vessel_body``: the vessel's PhysX body, whose velocity a released sphere leaves with (read only
        then, not every step)."""
        import sapien

        if self.geometry is None:
            return
        m = np.asarray(vessel_pose, dtype=float)
        if self.released < len(self.bodies):
            due = int(np.ceil(sunk_share(self.geometry, m) * len(self.bodies) - 1e-9))
            if self.released < due:
                outlet = lowest_outlet(self.geometry, m)
                body = self.bodies[self.released]
                body.entity.pose = sapien.Pose(p=(outlet - [0.0, 0.0, self.spec.radius_m + 0.002]).astype(np.float32))
                velocity = (np.asarray(vessel_body.linear_velocity)
                            + np.cross(np.asarray(vessel_body.angular_velocity), outlet - m[:3, 3]))
                body.disable_gravity = False
                body.set_linear_velocity(velocity.astype(np.float32))
                self.released += 1
            self.follow(m)
        for k in range(self.released):
            if k not in self.stopped and self.bodies[k].entity.pose.p[2] < FLOOR_Z_M:
                self.bodies[k].disable_gravity = True
                self.bodies[k].set_linear_velocity(np.zeros(3, dtype=np.float32))
                self.stopped.add(k)

    def positions(self) -> np.ndarray:
        return np.array([b.entity.pose.p for b in self.bodies], dtype=float)
