"""The MCAP layout of a demonstration: schema version, topics, the packed point-cloud fields and JSON schemas,
shared by the writer and the reader (docs/sim_tasks.md has the table).
"""

from __future__ import annotations

import numpy as np

SCHEMA = "affordgen.demo/1"
METADATA_NAME = "affordgen.demo"
WORLD_FRAME = "world"
TOPICS = {
    "joints": "/robot/joint_states",
    "ee": "/robot/ee_pose",
    "command": "/robot/command",
    "tf": "/tf",
    "goal": "/goal/pose",
    "points": "/camera/points",
    "annotations": "/annotations",
}


def object_topic(i: int) -> str:
    return "/object/pose" if i == 0 else f"/object_{i}/pose"


POINT_FIELDS = (
    ("x", 0, 7),
    ("y", 4, 7),
    ("z", 8, 7),
    ("red", 12, 1),
    ("green", 13, 1),
    ("blue", 14, 1),
    ("segment", 15, 1),
)
POINT_STRIDE = 16
COMMAND_SCHEMA = {
    "title": "affordgen.RobotCommand",
    "type": "object",
    "properties": {
        "step": {"type": "integer"},
        "action": {
            "type": "array",
            "items": {"type": "number"},
            "description": "7 joint targets (rad) and the gripper command",
        },
        "gripper_command": {"type": "number", "description": "+1 open, -1 closed"},
        "gripper_width": {"type": "number", "description": "distance between the fingers (m)"},
    },
}
ANNOTATION_SCHEMA = {"title": "affordgen.DemoAnnotations", "type": "object"}


def points_to_bytes(xyz: np.ndarray, rgb: np.ndarray, seg: np.ndarray) -> bytes:
    rec = np.zeros(
        len(xyz),
        dtype=np.dtype(
            {
                "names": ["x", "y", "z", "r", "g", "b", "s"],
                "formats": ["<f4", "<f4", "<f4", "u1", "u1", "u1", "u1"],
                "offsets": [0, 4, 8, 12, 13, 14, 15],
                "itemsize": POINT_STRIDE,
            }
        ),
    )
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rec["r"], rec["g"], rec["b"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    rec["s"] = seg
    return rec.tobytes()


def points_from_bytes(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    raw = np.frombuffer(data, dtype=np.uint8).reshape(-1, POINT_STRIDE)
    xyz = raw[:, :12].copy().view("<f4").reshape(-1, 3)
    return xyz, raw[:, 12:15].copy(), raw[:, 15].copy()


def fill_pose(msg, pq: np.ndarray) -> None:
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in pq[:3])
    msg.orientation.w, msg.orientation.x, msg.orientation.y, msg.orientation.z = (float(v) for v in pq[3:])


def pose_to_pq(pose) -> np.ndarray:
    return np.array(
        [
            pose.position.x,
            pose.position.y,
            pose.position.z,
            pose.orientation.w,
            pose.orientation.x,
            pose.orientation.y,
            pose.orientation.z,
        ]
    )
