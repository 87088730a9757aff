"""A CPU depth renderer: open3d's ``RaycastingScene`` (Embree) through the task camera's pixels.

Only the nearest surface along each pixel's ray is kept, so the robot hides the object and the object
the robot, as in the simulator's camera. Posing a mesh costs no rebuild: every mesh sits, in its own
frame, in one static scene built once (each at its own far-apart offset), and each pixel's ray is moved
into the frame of the mesh it is cast against instead (a rigid motion keeps distances along a ray). A
ray is cast against a mesh only where the mesh can be: its surface samples, posed and projected, mark
4 x 4-pixel blocks of the image (grown by one block), so about the mesh's silhouette is cast, not the
image. One ``cast_rays`` call per frame; the per-mesh hits are merged by a z-buffer.

``stride`` s > 1 casts only every s-th pixel in each direction (pixel ``(s*i + s//2, s*j + s//2)``, a
subset of the camera's own pixels, each ray exactly the camera's ray through it): a cloud of the same
surfaces, s^2 times sparser. The episodes stage uses it because its frames are 1024 farthest points of
the cloud anyway (docs/episodes.md, "Throughput": fidelity measured both ways).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from affordgen_ops.episodes.pinhole import Pinhole

#: Side of the image blocks a mesh's projected samples mark, in pixels.
BLOCK_PX = 4
#: Spacing of a mesh's surface samples (m): well under a block's footprint at the camera's distances.
SAMPLE_SPACING_M = 0.01
#: Distance between the meshes' copies in the one static scene (m): far beyond any ray's own hit.
COPY_SPACING_M = 20.0


@dataclass
class RenderedView:
    """One frame: the visible points (world, float32) with their labels, and the depth and label images.

    With ``stride`` s the images are of the cast pixels only: entry (i, j) is camera pixel
    (row s*i + s//2, column s*j + s//2)."""

    xyz: np.ndarray  #: (M, 3) float32
    segment: np.ndarray  #: (M,) uint8
    depth: np.ndarray  #: (H/s, W/s) float32 distance along the ray, inf where nothing was hit
    labels: np.ndarray  #: (H/s, W/s) uint8 label of the nearest surface (0 where nothing)
    stride: int = 1

    def depth_at(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        """Depth (along the ray) of the cast pixel covering camera pixels ``row``, ``col`` (int arrays)."""
        h, w = self.depth.shape
        return self.depth[np.minimum(row // self.stride, h - 1), np.minimum(col // self.stride, w - 1)]


def surface_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float = SAMPLE_SPACING_M) -> np.ndarray:
    """Points covering a mesh's surface at about ``spacing`` (deterministic), with its vertices' extremes."""
    import trimesh

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    count = int(np.clip(mesh.area / spacing**2, 64, 20000))
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=0)
    corners = np.r_[vertices.min(axis=0), vertices.max(axis=0)].reshape(2, 3)
    return np.concatenate([points, corners]).astype(np.float32)


@dataclass(frozen=True)
class _Grid:
    """The cast pixels of one stride: their rays, and the blocks (of ``block`` x ``block`` cast pixels)."""

    stride: int
    height: int  #: cast rows
    width: int  #: cast columns
    dirs: np.ndarray  #: (height * width, 3) float32 unit world directions
    scale: np.ndarray  #: (height * width,) float32 camera-z depth per unit ray distance
    block: int  #: cast pixels per block side
    padded_h: int  #: block rows, with two rings of blocks around the image (see ``_candidate_pixels``)
    padded_w: int
    #: padded block -> its cast pixels' flat indices (block * block each, -1 past the image's edge and in the
    #: rings, which hold no pixel)
    block_pixels: np.ndarray

    @classmethod
    def make(cls, camera: Pinhole, stride: int) -> _Grid:
        o = stride // 2
        dirs = camera.ray_directions[o::stride, o::stride]
        scale = camera.ray_depth_scale[o::stride, o::stride]
        height, width = dirs.shape[:2]
        block = -(-BLOCK_PX // stride)
        padded_h, padded_w = -(-height // block) + 4, -(-width // block) + 4
        bv, bu = np.meshgrid(np.arange(padded_h) - 2, np.arange(padded_w) - 2, indexing="ij")
        dv, du = np.meshgrid(np.arange(block), np.arange(block), indexing="ij")
        v = bv.reshape(-1, 1) * block + dv.reshape(1, -1)
        u = bu.reshape(-1, 1) * block + du.reshape(1, -1)
        inside = (v >= 0) & (v < height) & (u >= 0) & (u < width)
        pixels = np.where(inside, v * width + u, -1).astype(np.int64)
        return cls(stride, height, width, np.ascontiguousarray(dirs.reshape(-1, 3)),
                   np.ascontiguousarray(scale.reshape(-1)), block, padded_h, padded_w, pixels)


class DepthRenderer:
    """Renders posed meshes through ``camera``; ``nthreads`` is Embree's (1: one core, as benchmarked)."""

    def __init__(self, camera: Pinhole | None = None, nthreads: int = 1) -> None:
        self.camera = camera or Pinhole()
        self.nthreads = nthreads
        self._keys: list[str] = []
        self._geometry: list[tuple[np.ndarray, np.ndarray]] = []
        self._samples: list[np.ndarray] = []
        self._sample_cache: dict[tuple[int, ...], np.ndarray] = {}
        self._grids: dict[int, _Grid] = {}
        self._scene = None

    def add_mesh(self, key: str, vertices: np.ndarray, faces: np.ndarray) -> None:
        """Register a mesh (in its own frame) under ``key``; a key already there is kept (cached)."""
        if key in self._keys:
            return
        vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        faces = np.ascontiguousarray(faces, dtype=np.uint32)
        self._keys.append(key)
        self._geometry.append((vertices, faces))
        self._samples.append(surface_samples(vertices, faces))
        self._sample_cache.clear()
        self._scene = None

    def has_mesh(self, key: str) -> bool:
        return key in self._keys

    def _offset(self, index: int) -> np.ndarray:
        return np.array([COPY_SPACING_M * (index + 1), 0.0, 0.0], dtype=np.float64)

    def _grid(self, stride: int) -> _Grid:
        if stride < 1:
            raise ValueError(f"stride must be at least 1, not {stride}")
        if stride not in self._grids:
            self._grids[stride] = _Grid.make(self.camera, stride)
        return self._grids[stride]

    def _build(self):
        import open3d as o3d

        scene = o3d.t.geometry.RaycastingScene()
        for i, (vertices, faces) in enumerate(self._geometry):
            moved = (vertices + self._offset(i)).astype(np.float32)
            geometry_id = scene.add_triangles(o3d.core.Tensor(moved), o3d.core.Tensor(faces))
            if geometry_id != i:
                raise RuntimeError("open3d numbered the geometries out of order")
        self._scene = scene
        return scene

    def _item_samples(self, geometry: list[int]) -> np.ndarray:
        """Every item's surface samples as (items, S, 4) homogeneous points, an item with fewer than S
        repeating its first (the same blocks); cached per item list."""
        key = tuple(geometry)
        if key not in self._sample_cache:
            samples = [self._samples[g] for g in geometry]
            size = max(len(x) for x in samples)
            padded = np.ones((len(samples), size, 4), dtype=np.float32)
            for i, x in enumerate(samples):
                padded[i, :, :3] = x[0]
                padded[i, :len(x), :3] = x
            self._sample_cache[key] = padded
        return self._sample_cache[key]

    def _candidate_pixels(self, geometry: list[int], poses: np.ndarray, grid: _Grid
                          ) -> tuple[np.ndarray, np.ndarray]:
        """(item index, flat cast-pixel index) of every cast pixel a posed item may cover, grouped by item.

        The blocks are padded by two rings: the inner one takes samples just outside the image (it grows
        into the image's edge blocks), the outer one everything farther out (cleared before growing)."""
        cam = self.camera
        samples = self._item_samples(geometry)
        items = len(geometry)
        padded_h, padded_w = grid.padded_h, grid.padded_w
        block_px = float(grid.block * grid.stride)
        to_blocks = np.diag([1.0 / block_px, 1.0 / block_px, 1.0]) @ cam.intrinsic
        to_blocks[:2, 2] += 2.0  # the two rings
        projection = (to_blocks @ (cam.world2cam_cv @ poses)[:, :3, :]).astype(np.float32)  # (M, 3, 4)
        q = samples @ projection.transpose(0, 2, 1)  # (M, S, 3): padded block coordinates times camera z
        z = q[..., 2]
        front = z > cam.spec.near
        # Truncation is the floor here: whatever it rounds differently is below 0, clipped to the outer ring.
        uv = (q[..., :2] / np.where(front, z, np.float32(1.0))[..., None]).astype(np.int32)
        np.clip(uv, 0, np.array([padded_w - 1, padded_h - 1], np.int32), out=uv)
        flat = uv[..., 1] * padded_w + uv[..., 0] + (np.arange(items, dtype=np.int32) * (padded_h * padded_w))[:, None]
        blocks = np.zeros((items, padded_h, padded_w), dtype=bool)
        blocks.reshape(-1)[flat[front]] = True
        blocks[:, 0] = blocks[:, -1] = blocks[:, :, 0] = blocks[:, :, -1] = False
        blocks[~front.all(axis=1)] = True  # partly behind the camera plane: every block
        # Grow by one block (silhouette pixels between samples), on the flat array: a shift that crosses a row's
        # or an item's edge only moves blocks of the outer ring or into it, which holds no pixel.
        flat_blocks = blocks.reshape(-1)
        grown = flat_blocks.copy()
        grown[padded_w:] |= flat_blocks[:-padded_w]
        grown[:-padded_w] |= flat_blocks[padded_w:]
        step = grown.copy()
        grown[1:] |= step[:-1]
        grown[:-1] |= step[1:]
        item, block = np.divmod(np.flatnonzero(grown), padded_h * padded_w)
        pixel = np.take(grid.block_pixels, block, axis=0).reshape(-1)
        item = np.repeat(item, grid.block * grid.block)
        keep = pixel >= 0
        return item[keep], pixel[keep]

    def render(self, items: list[tuple[str, np.ndarray, int]], stride: int = 1) -> RenderedView:
        """Render ``(mesh key, 4x4 world pose, label)`` items at every ``stride``-th pixel; points nearer than
        ``near`` or past ``far`` (camera depth) are dropped, as SAPIEN's camera clips them."""
        import open3d as o3d

        cam = self.camera
        grid = self._grid(stride)
        n = grid.height * grid.width
        depth = np.full(n, np.inf, dtype=np.float32)
        labels = np.zeros(n, dtype=np.uint8)
        if items:
            scene = self._scene or self._build()
            geometry = [self._keys.index(key) for key, _, _ in items]
            poses = np.stack([np.asarray(pose, dtype=np.float64) for _, pose, _ in items])
            item, pixel = self._candidate_pixels(geometry, poses, grid)
            if len(item):
                rotations = poses[:, :3, :3]
                # the camera's eye in each mesh's frame (R^T (eye - t)), moved to that mesh's copy
                origins = np.einsum("kji,kj->ki", rotations, cam.eye - poses[:, :3, 3])
                origins[:, 0] += COPY_SPACING_M * (np.asarray(geometry) + 1)
                start = np.zeros((len(items), 6), dtype=np.float32)
                start[:, :3] = origins
                rays = np.take(start, item, axis=0)  # origins; the directions are written below
                dirs = np.take(grid.dirs, pixel, axis=0)
                rotations = rotations.astype(np.float32)
                bounds = np.searchsorted(item, np.arange(len(items) + 1))  # pixels come grouped by item
                for k in range(len(items)):
                    lo, hi = bounds[k], bounds[k + 1]
                    if lo < hi:
                        np.matmul(dirs[lo:hi], rotations[k], out=rays[lo:hi, 3:])  # R^T d, row-wise
                t = scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)["t_hit"].numpy()
                # A ray that misses its own mesh's copy meets the next copy only ~COPY_SPACING_M on: past the
                # far plane, or past half the spacing, it is no hit (inf, a miss, fails both).
                hit = t * grid.scale[pixel] <= min(cam.spec.far, COPY_SPACING_M / 2)
                t, pixel, item = t[hit], pixel[hit], item[hit]
                np.minimum.at(depth, pixel, t)  # z-buffer: the nearest hit of each pixel
                nearest = t == depth[pixel]
                labels[pixel[nearest]] = np.asarray([lab for _, _, lab in items], np.uint8)[item[nearest]]
        camera_z = depth * grid.scale
        valid = (camera_z >= cam.spec.near) & (camera_z <= cam.spec.far)  # inf fails the far test
        labels[~valid] = 0
        depth[~valid] = np.inf
        index = np.flatnonzero(valid)
        xyz = cam.eye.astype(np.float32) + depth[index][:, None] * np.take(grid.dirs, index, axis=0)
        return RenderedView(xyz, labels[index], depth.reshape(grid.height, grid.width),
                            labels.reshape(grid.height, grid.width), stride)
