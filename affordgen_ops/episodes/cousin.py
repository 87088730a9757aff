"""The simulated half of a digital-cousin frame: the Panda and the new mesh, posed from recorded states and
seen by the task camera (paper, "Point Cloud Digital Cousin Generation")."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from affordgen_ops.episodes.pinhole import Pinhole
from affordgen_ops.episodes.poses import pose_matrix
from affordgen_ops.episodes.raycast import DepthRenderer, RenderedView
from affordgen_ops.episodes.robot import PandaModel, panda_model
from affordgen_ops.sim.camera import FRONT_CAMERA, SEGMENT_OBJECT, SEGMENT_ROBOT, CameraSpec

OBJECT_KEY = "object"


class CousinRenderer:
    """Renders the robot at joint positions and the object (one mesh, K copies) at poses, depth-correctly.

    The link meshes are the robot's visual meshes; the object is its canonical mesh (the file the task
    environment simulated and rendered). ``nthreads`` is the ray caster's (1 = one core).
    """

    def __init__(self, object_mesh: Path | str, camera: CameraSpec = FRONT_CAMERA, nthreads: int = 1,
                 robot: PandaModel | None = None) -> None:
        import trimesh

        self.robot = robot or panda_model()
        self.camera = Pinhole(camera)
        self.renderer = DepthRenderer(self.camera, nthreads=nthreads)
        for link in self.robot.link_meshes:
            self.renderer.add_mesh(link.name, link.vertices, link.faces)
        mesh = trimesh.load(Path(object_mesh), force="mesh", process=False)
        self.renderer.add_mesh(OBJECT_KEY, np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32))

    def view(self, qpos: np.ndarray, object_poses: np.ndarray, stride: int = 1) -> RenderedView:
        """The visible robot and object points at ``qpos`` (9,) and ``object_poses`` (K, 7) p + wxyz, at every
        ``stride``-th pixel of the camera (``DepthRenderer.render``)."""
        items = [(link.name, pose, SEGMENT_ROBOT) for link, pose in
                 zip(self.robot.link_meshes, self.robot.link_poses(qpos), strict=True)]
        for pose in np.asarray(object_poses, dtype=float).reshape(-1, 7):
            items.append((OBJECT_KEY, pose_matrix(pose[:3], pose[3:]), SEGMENT_OBJECT))
        return self.renderer.render(items, stride)
