"""The Panda as the task environment builds it: its URDF, its visual meshes, forward kinematics.

The model is ManiSkill's own (``mani_skill.agents.robots.panda.Panda.urdf_path``, the file the task
environments load), parsed by SAPIEN's URDF loader, and posed by SAPIEN's Pinocchio model from the
recorded joint positions -- the 7 arm joints and the 2 fingers, in the articulation's active-joint order,
which is the order ``DemoRecorder`` and the trajectories parquet record. The robot stands at
``sim.scene.ROBOT_BASE``. No physics is stepped and nothing is rendered here: the scene exists only
so that SAPIEN can build the articulation whose kinematics Pinocchio reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class LinkMesh:
    """One robot link's visual geometry, in the link's frame (every visual record of the link merged)."""

    name: str
    index: int  #: the link's index in the articulation (Pinocchio's link order)
    vertices: np.ndarray  #: (V, 3) float32
    faces: np.ndarray  #: (F, 3) uint32


def _pose_matrix(pose) -> np.ndarray:
    return np.asarray(pose.to_transformation_matrix(), dtype=float)


class PandaModel:
    """Forward kinematics and visual meshes of the task environment's Panda."""

    def __init__(self, urdf_path: Path | str | None = None) -> None:
        import sapien
        import trimesh

        from affordgen_ops.sim.scene import ROBOT_BASE

        if urdf_path is None:
            from mani_skill.agents.robots.panda.panda import Panda

            urdf_path = Panda.urdf_path
        self.urdf_path = Path(urdf_path)
        self._scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])  # kinematics only: no render system
        loader = self._scene.create_urdf_loader()
        loader.fix_root_link = True
        builder = loader.parse(str(self.urdf_path))[0][0]
        visuals: dict[str, list] = {}
        for link_builder in builder.link_builders:
            visuals[link_builder.name] = list(link_builder.visual_records)
            link_builder.visual_records = []
        articulation = builder.build()
        self._articulation = articulation
        self._model = articulation.create_pinocchio_model()
        self.joint_names = [j.name for j in articulation.get_active_joints()]
        self.link_names = [link.name for link in articulation.get_links()]
        self.base = np.eye(4)
        self.base[:3, 3] = ROBOT_BASE
        meshes = []
        for index, name in enumerate(self.link_names):
            parts = []
            for record in visuals.get(name, []):
                if record.type != "file":
                    continue
                mesh = trimesh.load(record.filename, force="mesh", process=False)
                mesh.apply_scale(np.asarray(record.scale, dtype=float))
                mesh.apply_transform(_pose_matrix(record.pose))
                parts.append(mesh)
            if parts:
                merged = trimesh.util.concatenate(parts)
                meshes.append(LinkMesh(name, index, np.asarray(merged.vertices, np.float32),
                                       np.asarray(merged.faces, np.uint32)))
        self.link_meshes: list[LinkMesh] = meshes
        self._visual_indices = [m.index for m in meshes]

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def link_poses(self, qpos: np.ndarray) -> np.ndarray:
        """(L, 4, 4) world poses of the links with visual meshes (``link_meshes`` order) at ``qpos`` (9,)."""
        q = np.asarray(qpos, dtype=np.float64).reshape(-1)
        if q.shape != (self.dof,):
            raise ValueError(f"the Panda has {self.dof} joints, got {q.shape[0]} positions")
        self._model.compute_forward_kinematics(q)
        link_pose = self._model.get_link_pose
        return self.base @ np.array([link_pose(i).to_transformation_matrix() for i in self._visual_indices])

    def all_link_poses(self, qpos: np.ndarray) -> dict[str, np.ndarray]:
        """World pose of every link (visual or not) at ``qpos``, by name."""
        self._model.compute_forward_kinematics(np.asarray(qpos, dtype=np.float64).reshape(-1))
        return {n: self.base @ _pose_matrix(self._model.get_link_pose(i)) for i, n in enumerate(self.link_names)}


@cache
def panda_model() -> PandaModel:
    """The process's one Panda model (parsing the URDF and its meshes takes about a second)."""
    return PandaModel()
