"""The shared table scene of every AffordGen task: Franka Panda, table, one or two objects, a goal, a camera.

A task module subclasses ``AffordGenEnv`` and fills in a few hooks (ManiSkill's own structure):
``_build_goal`` places its goal object, ``_object_regions`` says where its objects start, and
``evaluate_state`` turns simulator state into a ``success.Verdict``. What this base class provides:

- the mesh as an option: ``gym.make(env_id, object_asset=ObjectAsset(...))`` or, at any reset,
  ``env.reset(options={"object_asset": ...})`` (the scene is rebuilt only when the asset changes);
  collision shapes from the cached convex decomposition (``convex.py``), checked after cooking;
- initial poses sampled within the task's pose range by the episode seed, or exactly as given with
  ``options={"object_pose": TablePose(...)}`` (or a 4x4 matrix; ``object_poses`` for two shoes);
- 100 Hz physics, 20 Hz control, joint-position control, ManiSkill's finger friction (2.0, patch radius);
- the front camera, whose workspace point cloud ``workspace_point_cloud`` renders on request whatever
  the observation mode (software Vulkan renders a frame in tens of milliseconds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import sapien
import sapien.physx as physx
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.utils import sapien_utils
from mani_skill.utils.building.actor_builder import ActorBuilder
from mani_skill.utils.scene_builder.table import TableSceneBuilder
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from affordgen_ops.conventions import TASKS, PoseRange, TaskSpec
from affordgen_ops.errors import AffordGenError
from affordgen_ops.sim import camera as cam
from affordgen_ops.sim.assets import ObjectAsset, source_asset
from affordgen_ops.sim.convex import convex_parts
from affordgen_ops.sim.success import Verdict

ROBOT_BASE = (-0.615, 0.0, 0.0)
#: Panda joint positions at reset: ManiSkill's "rest" keyframe, fingers open.
REST_QPOS = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4, 0.04, 0.04])
#: Height above its resting pose at which an object is placed, so it settles onto the table without popping.
DROP_CLEARANCE_M = 0.002
OBJECT_FRICTION = 1.0


@dataclass(frozen=True)
class TablePose:
    """An object's pose resting on the table: position of its canonical origin and yaw about z (degrees)."""

    x: float
    y: float
    yaw_deg: float

    def matrix(self, z: float = 0.0) -> np.ndarray:
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        out = np.eye(4)
        out[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        out[:3, 3] = [self.x, self.y, z]
        return out

    @staticmethod
    def from_matrix(matrix: np.ndarray) -> TablePose:
        m = np.asarray(matrix, dtype=float)
        return TablePose(float(m[0, 3]), float(m[1, 3]), math.degrees(math.atan2(m[1, 0], m[0, 0])))


@dataclass(frozen=True)
class Region:
    """Where an object may start: a box of positions around ``center`` and a yaw interval (paper's ranges).

    ``yaw_offset_deg`` maps the paper's interval (e.g. [0, 180]) onto world yaws, chosen per task so that
    every sampled pose leaves the affording point reachable from the robot's side of the table.
    """

    center: tuple[float, float]
    pose_range: PoseRange
    yaw_offset_deg: float = 0.0

    def sample(self, rng: np.random.RandomState) -> TablePose:
        r = self.pose_range
        x = self.center[0] + (rng.uniform() - 0.5) * r.x_extent_m
        y = self.center[1] + (rng.uniform() - 0.5) * r.y_extent_m
        yaw = rng.uniform(r.yaw_min_deg, r.yaw_max_deg) + self.yaw_offset_deg
        return TablePose(float(x), float(y), float(yaw))

    def contains(self, pose: TablePose, tol: float = 1e-6) -> bool:
        r = self.pose_range
        yaw = (pose.yaw_deg - self.yaw_offset_deg - r.yaw_min_deg) % 360.0 + r.yaw_min_deg
        return (
            abs(pose.x - self.center[0]) <= r.x_extent_m / 2 + tol
            and abs(pose.y - self.center[1]) <= r.y_extent_m / 2 + tol
            and r.yaw_min_deg - tol <= yaw <= r.yaw_max_deg + tol
        )


def pose_matrix(p: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """4x4 from a position and a (w, x, y, z) quaternion."""
    from scipy.spatial.transform import Rotation

    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat(np.asarray(q_wxyz, dtype=float), scalar_first=True).as_matrix()
    out[:3, 3] = p
    return out


def matrix_to_pq(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and (w, x, y, z) quaternion of a 4x4 pose."""
    from scipy.spatial.transform import Rotation

    m = np.asarray(matrix, dtype=float)
    return m[:3, 3].copy(), Rotation.from_matrix(m[:3, :3]).as_quat(scalar_first=True)


def to_sapien(matrix: np.ndarray) -> sapien.Pose:
    p, q = matrix_to_pq(matrix)
    return sapien.Pose(p=p.astype(np.float32), q=q.astype(np.float32))


def quat_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion (normalised here)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _entity(obj):
    """The SAPIEN entity of a ManiSkill actor or link (first sub-scene)."""
    first = obj._objs[0]
    return first.entity if hasattr(first, "entity") else first


def actor_matrix(actor) -> np.ndarray:
    """World pose of a ManiSkill actor or link (first sub-scene) as 4x4.

    Converted in numpy: ManiSkill's batched torch conversion costs more than a physics step on the CPU.
    On the CPU simulator the pose is read from SAPIEN directly, as ManiSkill reads it (an actor's entity
    pose, a link's ``entity_pose``): the same float32 values, without building a batched ``Pose`` (a
    pour reads its vessel's pose every control step).
    """
    first = actor._objs[0]
    if actor.scene.gpu_sim_enabled or not isinstance(first, sapien.Entity | physx.PhysxArticulationLinkComponent):
        raw = actor.pose.raw_pose[0].cpu().numpy().astype(float)  # the GPU simulator, an articulation's root
    else:
        pose = first.pose if isinstance(first, sapien.Entity) else first.entity_pose
        raw = np.concatenate([pose.p, pose.q]).astype(float)
    out = np.eye(4)
    out[:3, :3] = quat_matrix(raw[3:])
    out[:3, 3] = raw[:3]
    return out


class HullActorBuilder(ActorBuilder):
    """ManiSkill's actor builder plus convex hulls given as vertex arrays.

    SAPIEN's ``load_multiple`` (one file of many hulls) crashed on touching hulls in probes; cooking
    each hull from its own vertices does not.
    """

    def __init__(self) -> None:
        super().__init__()
        self._hulls: list[tuple[np.ndarray, physx.PhysxMaterial, float]] = []

    def add_hulls(self, hulls: list[np.ndarray], material: physx.PhysxMaterial, density: float) -> HullActorBuilder:
        self._hulls.extend((h, material, density) for h in hulls)
        return self

    def build_physx_component(self, link_parent=None):
        component = super().build_physx_component(link_parent)
        for vertices, material, density in self._hulls:
            try:
                shape = physx.PhysxCollisionShapeConvexMesh(vertices, np.ones(3, dtype=np.float32), material)
            except RuntimeError:  # cooking failed: counted by the caller
                continue
            shape.set_collision_groups(self.collision_groups)
            shape.set_density(density)
            component.attach(shape)
        return component


class AffordGenEnv(BaseEnv):
    """Base of the seven AffordGen task environments (see the module docstring)."""

    SUPPORTED_ROBOTS: ClassVar = ["panda"]
    SUPPORTED_OBS_MODES: ClassVar = ("state", "state_dict", "none", "pointcloud", "rgbd", "rgb", "sensor_data")
    TASK: ClassVar[str] = ""  #: the task's name in conventions.TASKS
    NUM_OBJECTS: ClassVar[int] = 1
    ANGULAR_DAMPING: ClassVar[float] = 0.5  #: 2.0 for hanging tasks: a hanging mug settles within seconds
    LINEAR_DAMPING: ClassVar[float] = 0.1

    def __init__(
        self,
        *args,
        robot_uids: str = "panda",
        object_asset: ObjectAsset | None = None,
        camera_spec: cam.CameraSpec = cam.FRONT_CAMERA,
        robot_init_qpos_noise: float = 0.0,
        **kwargs: Any,
    ) -> None:
        self.task_spec: TaskSpec = TASKS[self.TASK]
        self.object_asset = object_asset if object_asset is not None else source_asset(self.task_spec.category)
        if self.object_asset.category != self.task_spec.category:
            raise AffordGenError(
                f"{self.TASK} simulates a {self.task_spec.category}, not a {self.object_asset.category}"
            )
        self.camera_spec = camera_spec
        self.robot_init_qpos_noise = robot_init_qpos_noise
        self._built_identity: str | None = None
        self.objects: list = []
        self.goal = None
        self.object_poses0: list[np.ndarray] = []
        kwargs.setdefault("sim_backend", "cpu")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # ------------------------------------------------------------------ ManiSkill configuration
    @property
    def _default_sim_config(self) -> SimConfig:
        return SimConfig(
            sim_freq=100, control_freq=20, scene_config=SceneConfig(solver_position_iterations=20, contact_offset=0.01)
        )

    @property
    def _default_sensor_configs(self):
        return [cam.camera_config(self.camera_spec)]

    @property
    def _default_human_render_camera_configs(self):
        from mani_skill.sensors.camera import CameraConfig

        pose = sapien_utils.look_at([0.35, -0.55, 0.5], [-0.12, 0.05, 0.08])
        return CameraConfig("render_camera", pose, 512, 512, 1.0, 0.01, 100)

    def _load_agent(self, options: dict) -> None:
        super()._load_agent(options, sapien.Pose(p=list(ROBOT_BASE)))

    # ------------------------------------------------------------------ hooks for task modules
    def _build_goal(self) -> None:
        """Build ``self.goal`` (a static actor) and whatever the task's success needs about it."""
        raise NotImplementedError

    def _object_regions(self) -> list[Region]:
        """One start region per object."""
        raise NotImplementedError

    def evaluate_state(self) -> Verdict:
        """The keypoint verdict: success judged with the mesh's keypoints (``object_asset.keypoints``).

        Kept beside the physical one (``physical_verdict``); on a mesh whose keypoints were transferred it
        grades a trajectory by the points it was planned from, so it never decides alone."""
        raise NotImplementedError

    def physical_verdict(self) -> Verdict:
        """The task's success from physics alone: contacts, speeds, poses and the mesh's own geometry."""
        raise NotImplementedError

    # ------------------------------------------------------------------ scene
    def reset(self, seed=None, options: dict | None = None):
        options = dict(options or {})
        asset = options.get("object_asset")
        if asset is not None:
            if asset.category != self.task_spec.category:
                raise AffordGenError(f"{self.TASK} simulates a {self.task_spec.category}, not a {asset.category}")
            self.object_asset = asset
        if self._built_identity is not None and self._built_identity != self.object_asset.identity:
            options["reconfigure"] = True
        return super().reset(seed=seed, options=options)

    def _load_scene(self, options: dict) -> None:
        self.table_scene = TableSceneBuilder(env=self, robot_init_qpos_noise=0.0)
        self.table_scene.build()
        self.objects = [self._build_object(self.object_asset, f"object_{i}") for i in range(self.NUM_OBJECTS)]
        self._built_identity = self.object_asset.identity
        self._build_goal()

    def _after_reconfigure(self, options: dict) -> None:
        labels: dict[int, int] = {}
        for link in self.agent.robot.links:
            labels[int(link._objs[0].entity.per_scene_id)] = cam.SEGMENT_ROBOT
        for obj in self.objects:
            labels[int(obj._objs[0].per_scene_id)] = cam.SEGMENT_OBJECT
        for goal in self._goal_actors():
            labels[int(goal._objs[0].per_scene_id)] = cam.SEGMENT_GOAL
        self.segment_of_id = labels

    def _goal_actors(self) -> list:
        return [self.goal] if self.goal is not None else []

    def _build_object(self, asset: ObjectAsset, name: str):
        _, hulls = convex_parts(asset.mesh_path, asset.decomposition)
        volume = sum(float(h.volume) for h in hulls)
        builder = HullActorBuilder().set_scene(self.scene)
        material = physx.PhysxMaterial(OBJECT_FRICTION, OBJECT_FRICTION, 0.0)
        builder.add_hulls(
            [np.asarray(h.vertices, dtype=np.float32) for h in hulls], material, density=asset.mass / max(volume, 1e-9)
        )
        if self.scene.can_render():
            builder.add_visual_from_file(
                str(asset.mesh_path),
                material=sapien.render.RenderMaterial(base_color=[0.2, 0.45, 0.8, 1.0], roughness=0.6),
            )
        builder.initial_pose = sapien.Pose(p=[0.0, 0.0, 1.0 + len(self.objects)])
        actor = builder.build(name=name)
        self._hull_points = np.vstack([np.asarray(h.vertices, dtype=float) for h in hulls])
        component = actor._objs[0].find_component_by_type(physx.PhysxRigidDynamicComponent)
        if len(component.collision_shapes) != len(hulls):  # PhysX skips hulls it cannot cook, silently
            raise AffordGenError(
                f"{asset.mesh_path.name}: only {len(component.collision_shapes)} of {len(hulls)} "
                "convex hulls could be cooked by PhysX"
            )
        ratio = asset.mass / max(float(component.mass), 1e-9)  # cooking simplifies hulls: set the mass exactly
        component.mass = asset.mass
        component.inertia = np.asarray(component.inertia, dtype=np.float32) * ratio
        component.angular_damping = self.ANGULAR_DAMPING
        component.linear_damping = self.LINEAR_DAMPING
        return actor

    # ------------------------------------------------------------------ episodes
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        self.table_scene.initialize(env_idx)
        qpos = REST_QPOS.copy()
        if self.robot_init_qpos_noise > 0:
            qpos[:7] += self._episode_rng.normal(0, self.robot_init_qpos_noise, 7)
        self.agent.reset(qpos)
        self.agent.robot.set_pose(sapien.Pose(p=list(ROBOT_BASE)))
        poses = self._initial_poses(options)
        self.object_poses0 = []
        for obj, pose in zip(self.objects, poses, strict=True):
            matrix = pose.matrix(DROP_CLEARANCE_M) if isinstance(pose, TablePose) else np.asarray(pose, dtype=float)
            self.object_poses0.append(matrix)
            obj.set_pose(Pose.create(to_sapien(matrix)))
            obj.set_linear_velocity(torch.zeros(3))
            obj.set_angular_velocity(torch.zeros(3))

    def _initial_poses(self, options: dict) -> list:
        """The given poses (``object_pose``/``object_poses``) or poses sampled within the regions."""
        given = options.get("object_poses")
        if given is None and options.get("object_pose") is not None:
            given = [options["object_pose"]]
        if given is not None:
            given = [self._as_pose(p) for p in given]
            if len(given) != self.NUM_OBJECTS:
                raise AffordGenError(f"{self.TASK} needs {self.NUM_OBJECTS} object poses, got {len(given)}")
            return given
        return self.sample_poses(self._episode_rng)

    def sample_poses(self, rng: np.random.RandomState) -> list[TablePose]:
        """Initial poses within the task's regions (a task with two objects keeps them apart)."""
        return [region.sample(rng) for region in self._object_regions()]

    def poses_apart(self, poses: list[TablePose]) -> bool:
        """Whether objects at ``poses`` start clear of each other (always, for one object); generation draws
        its own poses and keeps only those a task would sample."""
        return True

    @staticmethod
    def _as_pose(pose: Any) -> TablePose | np.ndarray:
        if isinstance(pose, TablePose):
            return pose
        if isinstance(pose, dict):
            return TablePose(float(pose["x"]), float(pose["y"]), float(pose.get("yaw_deg", 0.0)))
        arr = np.asarray(pose, dtype=float)
        if arr.shape == (4, 4):
            return arr
        if arr.shape == (7,):
            return pose_matrix(arr[:3], arr[3:])
        if arr.shape == (3,):
            return TablePose(*arr.tolist())
        raise AffordGenError(
            f"an object pose must be a TablePose, (x, y, yaw_deg), p+wxyz or 4x4, got shape {arr.shape}"
        )

    # ------------------------------------------------------------------ state and success
    def object_matrix(self, i: int = 0) -> np.ndarray:
        return actor_matrix(self.objects[i])

    def goal_matrix(self) -> np.ndarray:
        return actor_matrix(self.goal)

    def tcp_matrix(self) -> np.ndarray:
        return actor_matrix(self.agent.tcp)

    def contact_forces(self, pairs: list[tuple]) -> list[np.ndarray]:
        """Net contact force (N, on the first of each pair) for each pair of actors/links, in one pass.

        ManiSkill's pairwise query fetches every contact of the scene per pair; a task's success needs
        four pairs each control step.
        """
        entities = [(_entity(a), _entity(b)) for a, b in pairs]
        out = [np.zeros(3) for _ in pairs]
        for contact in self.scene.px.get_contacts():
            e0, e1 = contact.bodies[0].entity, contact.bodies[1].entity
            for k, (a, b) in enumerate(entities):
                sign = 1.0 if (e0 == a and e1 == b) else -1.0 if (e0 == b and e1 == a) else 0.0
                if sign:
                    out[k] += sign * np.sum([point.impulse for point in contact.points], axis=0)
        return [f / self.scene.px.timestep for f in out]

    def contact_state(self, i: int = 0) -> dict[str, bool]:
        """Whether object ``i`` is grasped (ManiSkill's criterion: both fingers push it, >= 0.5 N, within 85
        degrees of their closing direction) and whether it touches the table and the goal."""
        agent = self.agent
        left, right, table, goal = self.contact_forces([
            (agent.finger1_link, self.objects[i]), (agent.finger2_link, self.objects[i]),
            (self.objects[i], self.table_scene.table), (self.objects[i], self.goal),
        ])
        grasped = True
        for force, link, sign in ((left, agent.finger1_link, 1.0), (right, agent.finger2_link, -1.0)):
            direction = sign * actor_matrix(link)[:3, 1]
            norm = float(np.linalg.norm(force))
            angle = np.degrees(np.arccos(np.clip(np.dot(direction, force) / max(norm, 1e-9), -1, 1)))
            grasped &= norm >= 0.5 and angle <= 85.0
        return {"grasped": bool(grasped), "table": float(np.linalg.norm(table)) > 1e-3,
                "goal": float(np.linalg.norm(goal)) > 1e-3}

    def object_contacts(self, i: int = 0) -> dict[str, bool]:
        """Whether object ``i`` touches the table, the goal, the robot (any link) or another object, in one pass
        over the scene's contacts (a contact counts when its impulse is above ~1e-3 N over a step)."""
        obj = _entity(self.objects[i])
        label = {_entity(self.table_scene.table): "table", _entity(self.goal): "goal"}
        for link in self.agent.robot.links:
            label[_entity(link)] = "robot"
        for j, other in enumerate(self.objects):
            if j != i:
                label[_entity(other)] = "object"
        impulse = dict.fromkeys(("table", "goal", "robot", "object"), 0.0)
        for contact in self.scene.px.get_contacts():
            e0, e1 = contact.bodies[0].entity, contact.bodies[1].entity
            other = e1 if e0 == obj else e0 if e1 == obj else None
            if other is None or other not in label:
                continue
            impulse[label[other]] += float(np.linalg.norm(np.sum([p.impulse for p in contact.points], axis=0)))
        return {k: v / self.scene.px.timestep > 1e-3 for k, v in impulse.items()}

    def lowest_z(self, i: int = 0) -> float:
        """World height of object ``i``'s lowest collision-hull vertex (all objects share one mesh)."""
        m = self.object_matrix(i)
        return float(np.min(self._hull_points @ m[2, :3] + m[2, 3]))

    def is_grasping(self, i: int = 0) -> bool:
        return self.contact_state(i)["grasped"]

    def in_contact(self, a, b, min_force: float = 1e-3) -> bool:
        return float(np.linalg.norm(self.contact_forces([(a, b)])[0])) > min_force

    def speeds(self, i: int = 0) -> tuple[float, float]:
        obj = self.objects[i]
        return float(torch.linalg.norm(obj.linear_velocity[0])), float(torch.linalg.norm(obj.angular_velocity[0]))

    def pour_tilt_deg(self, function_point: np.ndarray, max_tilt_deg: float) -> float | None:
        """The tilt a skill must reach to empty the held vessel toward ``function_point``; None for a task
        that pours nothing (``sim.teapot_pour.PourEnv`` answers from the vessel's shape)."""
        return None

    def has_keypoints(self) -> bool:
        """Whether the mesh carries the task's keypoints (a mesh evaluated without any is scored by physics only)."""
        spec = self.task_spec
        return all(k in self.object_asset.keypoints for k in (spec.affording_point, spec.function_point))

    def verdicts(self) -> tuple[Verdict, Verdict | None]:
        """(physical, keypoint) verdicts of the current state; the physical one is the task's success, the
        keypoint one None on a mesh without the task's keypoints."""
        return self.physical_verdict(), self.evaluate_state() if self.has_keypoints() else None

    def evaluate(self) -> dict:
        """ManiSkill's info: ``success`` is the physical verdict (``physical_*`` its checks); the keypoint
        verdict's checks and metrics keep their names, ``keypoint_success`` its overall result."""
        physical, keypoint = self.verdicts()
        out = {"success": torch.tensor([physical.success], device=self.device)}
        if keypoint is not None:
            out["keypoint_success"] = torch.tensor([keypoint.success], device=self.device)
        for prefix, verdict in (("", keypoint), ("physical_", physical)):
            if verdict is None:
                continue
            for k, v in verdict.checks.items():
                out[prefix + k] = torch.tensor([v], device=self.device)
            for k, v in verdict.metrics.items():
                out[prefix + k] = torch.tensor([v], device=self.device, dtype=torch.float32)
        return out

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return info["success"].float()

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict):
        return self.compute_dense_reward(obs, action, info)

    def _get_obs_extra(self, info: dict) -> dict:
        extra = {"tcp_pose": self.agent.tcp.pose.raw_pose}
        for i, obj in enumerate(self.objects):
            extra[f"object_{i}_pose"] = obj.pose.raw_pose
        extra["goal_pose"] = self.goal.pose.raw_pose
        return extra

    # ------------------------------------------------------------------ camera
    def get_obs(self, info: dict | None = None, unflattened: bool = False):
        """``obs_mode="pointcloud"`` observes the processed workspace cloud (not ManiSkill's raw one):
        ``{"agent": ..., "extra": ..., "pointcloud": {"xyz": (1, N, 3), "rgb": (1, N, 3), "segment": (1, N)}}``."""
        if self._obs_mode != "pointcloud":
            return super().get_obs(info, unflattened)
        if info is None:
            info = self.get_info()
        pc = self.workspace_point_cloud()
        return {
            "agent": self._get_obs_agent(),
            "extra": self._get_obs_extra(info),
            "pointcloud": {
                "xyz": torch.from_numpy(pc.xyz)[None],
                "rgb": torch.from_numpy(pc.rgb)[None],
                "segment": torch.from_numpy(pc.segment)[None],
            },
        }

    def workspace_point_cloud(
        self, num_points: int = cam.NUM_POINTS, crop: cam.WorkspaceCrop = cam.DEFAULT_CROP
    ) -> cam.PointCloud:
        """The front camera's cropped, FPS-sampled point cloud with segment labels, in the world frame."""
        xyz, rgb, ids = cam.render_camera(self, self.camera_spec.uid, color=self.camera_spec.color)
        return cam.process_point_cloud(xyz, rgb, cam.labels_for_ids(ids, self.segment_of_id), crop, num_points)
