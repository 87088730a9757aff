"""An edge keypoint placed on the edge: the middle of the blade's cutting edge, found on the mesh.

A blade's cutting edge (``blade_edge_mid``, the middle of the edge) is a line a fraction of a millimetre
thick along a blade that looks the same from one end to the other, which image features see least well:
votes land between the spine and the edge, and anywhere along the blade (12 mm toward the heel on
``knife_generated_4003``, confidence 0.31). Where the point lands matters physically: the skill puts it on
the food, so a point voted toward the heel of a knife whose heel or bolster hangs below the edge line
puts the heel on the food first and holds the edge 8 mm above it (issue 17: 0 of 5 poses cut).

What the point is *for* is geometric: the middle of what cuts. ``refine_edge`` finds the blade's cutting
edge on the mesh (``sim.blade.blade_edge``: the tool's thin part along its long axis, and in each slice of
it the outermost point toward the edge, canonical -y), takes the middle of its span along the blade, and
there the mesh's outermost point toward the edge in the section across the blade. Where no blade is found,
or that point lies more than ``max_move`` from the estimate (the estimate is not on this blade), the
estimate is kept. Over the yield benchmark's 12 generated knives the middle found so is 2.6 mm from the
generator's ground truth on average (at most 5.9 mm), the voted point 4.8 mm (at most 12.1 mm).

The physical cut check (``success.physical_cut_success``) stays a check of physics: PhysX's knife-food
contact and the edge's points on the food's top face. It shares with this refinement only where the mesh's
edge is, a fact of the geometry, never a keypoint.
"""

from __future__ import annotations

import numpy as np
import trimesh

#: Keypoints that name the middle of an edge, and the canonical direction the edge faces (knives and saws
#: lie flat with the blade toward +x and the cutting edge toward -y, ``conventions.CANONICAL_DIRECTION``).
EDGE_KEYPOINTS: dict[str, tuple[float, float, float]] = {"blade_edge_mid": (0.0, -1.0, 0.0)}
#: The blade's long axis (canonical): the sections across the blade are planes normal to it.
BLADE_AXIS = (1.0, 0.0, 0.0)


def refine_edge(mesh: trimesh.Trimesh, estimate: np.ndarray, direction=(0.0, -1.0, 0.0),
                max_move: float = 0.03) -> tuple[np.ndarray, float]:
    """The middle of the blade's cutting edge near ``estimate`` (canonical frame) and how far it moved (m);
    (estimate, 0) where the mesh has no blade or the point found is more than ``max_move`` away."""
    from affordgen_ops.sim.blade import blade_edge

    estimate = np.asarray(estimate, dtype=float)
    facing = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    axis = np.asarray(BLADE_AXIS, dtype=float)
    try:
        edge = blade_edge(mesh, trim_fraction=0.0)
    except ValueError:  # no thin part along the long axis: not a blade
        return estimate, 0.0
    if len(edge) < 2:
        return estimate, 0.0
    along = edge @ axis
    middle = estimate + (0.5 * (along.min() + along.max()) - estimate @ axis) * axis
    section = mesh.section(plane_origin=middle, plane_normal=axis)
    if section is None or len(section.vertices) == 0:
        return estimate, 0.0
    points = np.asarray(section.vertices, dtype=float)
    point = points[np.argmax(points @ facing)]
    moved = float(np.linalg.norm(point - estimate))
    if moved > max_move:
        return estimate, 0.0
    return point, moved
