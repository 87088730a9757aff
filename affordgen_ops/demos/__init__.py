"""Recorded demonstrations: the MCAP schema, the recorder, grasp-time detection, annotations, user imports.

A source demonstration (paper, "Source Demonstration Pre-processing") holds, per control step, the
robot's joint positions and velocities, the end-effector (TCP) pose, the gripper's width and command,
the action sent, the poses of the object(s) and the goal, and the front camera's workspace point
cloud with segment labels; and, per demonstration, the annotations the later stages use: the grasp
time (detected from the gripper width, never copied from a plan), the skill segment, and the affording
and function points in the object's canonical frame.

It is stored as MCAP (``SCHEMA``, module ``schema``; docs/sim_tasks.md has the table) with Foxglove's well-known
protobuf schemas where they fit, so the file opens in Foxglove's 3D panel: ``foxglove.JointStates``,
``foxglove.PoseInFrame``, ``foxglove.FrameTransforms``, ``foxglove.PointCloud``; the action and
gripper state are JSON messages; the per-demonstration record is the MCAP metadata ``affordgen.demo``.
``read_demo`` is the one function later stages read demonstrations with.

One module per concept: ``data`` (``Demo`` and its annotations), ``grasps`` (grasp times from the gripper
width), ``recorder`` (from the simulator), ``annotations`` (made, read from a user's file, checked),
``schema``, ``writer`` and ``reader`` (the MCAP file), ``importers`` (a user's MCAP or ManiSkill ``.h5``).
"""

from affordgen_ops.demos.annotations import (
    GRASP_TOLERANCE_STEPS,
    annotate,
    apply_user_annotations,
    check_annotations,
    read_annotation_file,
)
from affordgen_ops.demos.data import Demo, DemoAnnotations, DemoError, SkillSegment
from affordgen_ops.demos.grasps import CLOSE_DROP_M, EMPTY_WIDTH_M, ONSET_TOLERANCE_M, detect_grasp_step, detect_grasps
from affordgen_ops.demos.importers import demo_from_maniskill_h5, import_demo
from affordgen_ops.demos.reader import read_demo
from affordgen_ops.demos.recorder import DemoRecorder
from affordgen_ops.demos.schema import METADATA_NAME, SCHEMA, TOPICS, WORLD_FRAME, object_topic
from affordgen_ops.demos.writer import write_demo

__all__ = [
    "CLOSE_DROP_M",
    "EMPTY_WIDTH_M",
    "GRASP_TOLERANCE_STEPS",
    "METADATA_NAME",
    "ONSET_TOLERANCE_M",
    "SCHEMA",
    "TOPICS",
    "WORLD_FRAME",
    "Demo",
    "DemoAnnotations",
    "DemoError",
    "DemoRecorder",
    "SkillSegment",
    "annotate",
    "apply_user_annotations",
    "check_annotations",
    "demo_from_maniskill_h5",
    "detect_grasp_step",
    "detect_grasps",
    "import_demo",
    "object_topic",
    "read_annotation_file",
    "read_demo",
    "write_demo",
]
