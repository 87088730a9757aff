"""Goal objects (cup, mug rack, food block, shoe rack), built from exact primitive shapes.

A goal object stays fixed (static) in every episode of a task, so it is built from boxes and cylinders
whose collision is exact -- no convex decomposition, no hull that could close the cup's opening -- and
whose named keypoints (``conventions.KEYPOINTS``) and success geometry follow from a few dimensions.
Frames follow ``conventions.CANONICAL_DIRECTION``: z up, resting on z = 0; the rack's prong toward +x,
the food's and shoe rack's long axis along x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien

COLOR = {
    "cup": (0.85, 0.85, 0.9, 1.0),
    "mug_rack": (0.55, 0.35, 0.2, 1.0),
    "food_block": (0.95, 0.75, 0.3, 1.0),
    "shoe_rack": (0.45, 0.45, 0.5, 1.0),
}


def _material(category: str):
    return sapien.render.RenderMaterial(base_color=list(COLOR[category]), roughness=0.7)


def _box(builder, center, half, category: str, render: bool) -> None:
    pose = sapien.Pose(p=list(center))
    builder.add_box_collision(pose=pose, half_size=list(half))
    if render:
        builder.add_box_visual(pose=pose, half_size=list(half), material=_material(category))


def _cylinder_z(
    builder, center, radius, half_length, category: str, render: bool, tilt: sapien.Pose | None = None
) -> None:
    """A cylinder along z (SAPIEN's cylinders lie along their local x)."""
    q = (tilt or sapien.Pose()).q
    along_z = sapien.Pose(q=[np.sqrt(0.5), 0.0, -np.sqrt(0.5), 0.0])  # x -> z
    pose = sapien.Pose(p=list(center), q=q) * along_z
    builder.add_cylinder_collision(pose=pose, radius=radius, half_length=half_length)
    if render:
        builder.add_cylinder_visual(pose=pose, radius=radius, half_length=half_length, material=_material(category))


@dataclass(frozen=True)
class Cup:
    """An open cylinder: walls of boxes around the rim, a solid bottom."""

    rim_radius: float = 0.042
    height: float = 0.085
    wall: float = 0.006
    segments: int = 16
    category: str = "cup"

    def keypoints(self) -> dict[str, np.ndarray]:
        return {"rim_center": np.array([0.0, 0.0, self.height])}

    def add_shapes(self, builder, render: bool) -> None:
        _cylinder_z(builder, (0, 0, 0.005), self.rim_radius, 0.005, self.category, render)
        half_w = self.rim_radius * np.tan(np.pi / self.segments) + self.wall / 2
        for i in range(self.segments):
            a = 2 * np.pi * i / self.segments
            r = self.rim_radius - self.wall / 2
            pose = sapien.Pose(p=[r * np.cos(a), r * np.sin(a), self.height / 2], q=_yaw_q(a))
            builder.add_box_collision(pose=pose, half_size=[self.wall / 2, half_w, self.height / 2])
            if render:
                builder.add_box_visual(
                    pose=pose, half_size=[self.wall / 2, half_w, self.height / 2], material=_material(self.category)
                )


@dataclass(frozen=True)
class MugRack:
    """A base plate, a vertical post and one prong leaving its top toward +x, tilted up (an L-shaped tree).

    The prong sits at the post's top so that a hand holding a mug's handle from above never meets the
    post; its upward tilt keeps a hanging handle from sliding off the tip.
    """

    post_height: float = 0.22
    post_radius: float = 0.012
    prong_length: float = 0.13
    prong_radius: float = 0.0055
    prong_tilt_deg: float = 12.0
    base_half: float = 0.08
    category: str = "mug_rack"

    @property
    def prong_base(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.post_height - 0.012])

    @property
    def prong_direction(self) -> np.ndarray:
        t = np.radians(self.prong_tilt_deg)
        return np.array([np.cos(t), 0.0, np.sin(t)])

    def keypoints(self) -> dict[str, np.ndarray]:
        return {"prong_tip": self.prong_base + self.prong_length * self.prong_direction}

    def add_shapes(self, builder, render: bool) -> None:
        _box(builder, (0, 0, 0.006), (self.base_half, self.base_half, 0.006), self.category, render)
        _cylinder_z(
            builder, (0, 0, self.post_height / 2), self.post_radius, self.post_height / 2, self.category, render
        )
        center = self.prong_base + self.prong_direction * self.prong_length / 2
        pose = sapien.Pose(p=list(center), q=_pitch_q(-np.radians(self.prong_tilt_deg)))  # x axis tilted up
        builder.add_cylinder_collision(pose=pose, radius=self.prong_radius, half_length=self.prong_length / 2)
        if render:
            builder.add_cylinder_visual(
                pose=pose,
                radius=self.prong_radius,
                half_length=self.prong_length / 2,
                material=_material(self.category),
            )


@dataclass(frozen=True)
class FoodBlock:
    """A block of food (a loaf, a block of cheese), long axis x, on a cutting board raised on a stand.

    The stand lifts the food so that a hand holding a knife edge-down -- the fingers' closing axis,
    along which the Panda's hand is 20 cm wide, then vertical -- stays clear of the table. Its height is
    set by the narrowest blade the knife generator makes (18 mm spine to edge, ``meshes.generators.knife``):
    on a 6 cm stand, with the edge on the food, the wrist (``panda_link7``) came 9 mm above the table over a
    34 mm blade and reached it over a 19 mm one, which then could not cut; 9 cm leaves about 3 cm.
    """

    half_size: tuple[float, float, float] = (0.07, 0.035, 0.022)  #: half extents of the food
    stand_height: float = 0.09
    board_margin: float = 0.02
    category: str = "food_block"

    @property
    def height(self) -> float:
        """Height of the food's top above the table."""
        return self.stand_height + 2 * self.half_size[2]

    @property
    def food_height(self) -> float:
        return 2 * self.half_size[2]

    def keypoints(self) -> dict[str, np.ndarray]:
        return {"top_center": np.array([0.0, 0.0, self.height])}

    def add_shapes(self, builder, render: bool) -> None:
        hx, hy, hz = self.half_size
        m = self.board_margin
        _box(builder, (0, 0, self.stand_height / 2), (hx + m, hy + m, self.stand_height / 2), "shoe_rack", render)
        _box(builder, (0, 0, self.stand_height + hz), self.half_size, self.category, render)


@dataclass(frozen=True)
class ShoeRack:
    """A low shelf, long axis x, open toward -y, with a back rail; two shoe places on its top face."""

    half_length: float = 0.26
    half_depth: float = 0.16
    shelf_height: float = 0.05
    rail_height: float = 0.12
    slot_offset: float = 0.12  #: the shoe places at x = -offset, +offset
    slot_depth: float = -0.015  #: and at this y (a little toward the open side, away from the rail)
    category: str = "shoe_rack"

    def keypoints(self) -> dict[str, np.ndarray]:
        return {
            "shelf_left": np.array([-self.slot_offset, self.slot_depth, self.shelf_height]),
            "shelf_right": np.array([self.slot_offset, self.slot_depth, self.shelf_height]),
        }

    def add_shapes(self, builder, render: bool) -> None:
        h = self.shelf_height / 2
        _box(builder, (0, 0, h), (self.half_length, self.half_depth, h), self.category, render)
        rail = (self.rail_height - self.shelf_height) / 2
        _box(
            builder,
            (0, self.half_depth - 0.01, self.shelf_height + rail),
            (self.half_length, 0.01, rail),
            self.category,
            render,
        )


GoalObject = Cup | MugRack | FoodBlock | ShoeRack


def build_goal(scene, goal: GoalObject, pose: sapien.Pose, name: str = "goal"):
    """Build ``goal`` as a static actor at ``pose``; returns the ManiSkill ``Actor``."""
    builder = scene.create_actor_builder()
    goal.add_shapes(builder, render=scene.can_render())
    builder.initial_pose = pose
    return builder.build_static(name=name)


def _yaw_q(a: float) -> list[float]:
    return [np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)]


def _pitch_q(a: float) -> list[float]:
    return [np.cos(a / 2), 0.0, np.sin(a / 2), 0.0]
