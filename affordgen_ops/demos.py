"""Recorded demonstrations: the MCAP schema, the recorder, grasp-time detection, annotations, user imports.

A source demonstration (paper, "Source Demonstration Pre-processing") holds, per control step, the
robot's joint positions and velocities, the end-effector (TCP) pose, the gripper's width and command,
the action sent, the poses of the object(s) and the goal, and the front camera's workspace point
cloud with segment labels; and, per demonstration, the annotations the later stages use: the grasp
time (detected from the gripper width, never copied from a plan), the skill segment, and the affording
and function points in the object's canonical frame.

It is stored as MCAP (``SCHEMA`` below; docs/sim_tasks.md has the table) with Foxglove's well-known
protobuf schemas where they fit, so the file opens in Foxglove's 3D panel: ``foxglove.JointStates``,
``foxglove.PoseInFrame``, ``foxglove.FrameTransforms``, ``foxglove.PointCloud``; the action and
gripper state are JSON messages; the per-demonstration record is the MCAP metadata ``affordgen.demo``.
``read_demo`` is the one function later stages read demonstrations with.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.conventions import KEYPOINTS, TASKS
from affordgen_ops.errors import AffordGenError
from affordgen_ops.storage import atomic_path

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
#: Gripper width (m) below the open width at which the fingers count as closing; hysteresis for opening.
CLOSE_DROP_M = 0.004
#: A step whose width is within this of the open width is still open (the closing's onset is the last one).
ONSET_TOLERANCE_M = 2e-4
#: A closure that ends narrower than this holds nothing: not a grasp.
EMPTY_WIDTH_M = 0.002
#: How far (control steps) a user's own grasp time may differ from the detected one.
GRASP_TOLERANCE_STEPS = 5


def object_topic(i: int) -> str:
    return "/object/pose" if i == 0 else f"/object_{i}/pose"


class DemoError(AffordGenError):
    """A demonstration or its annotation file cannot be used; the message names the file and why."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path.name}: {problem}")


# --------------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SkillSegment:
    """One grasp-and-skill of an object: the grasp time and the skill segment, half-open [start, end)."""

    object_index: int
    grasp_step: int
    skill_start: int
    skill_end: int


@dataclass
class DemoAnnotations:
    """What the paper extracts from a source demonstration."""

    segments: list[SkillSegment]
    affording_point_name: str
    function_point_name: str
    affording_point: np.ndarray  #: object canonical frame
    function_point: np.ndarray  #: object canonical frame

    @property
    def grasp_step(self) -> int:
        return self.segments[0].grasp_step

    @property
    def skill_start(self) -> int:
        return self.segments[0].skill_start

    @property
    def skill_end(self) -> int:
        return self.segments[0].skill_end

    def to_json(self) -> dict[str, Any]:
        return {
            "segments": [vars(s) for s in self.segments],
            "affording_point": {"name": self.affording_point_name, "xyz": np.asarray(self.affording_point).tolist()},
            "function_point": {"name": self.function_point_name, "xyz": np.asarray(self.function_point).tolist()},
        }

    @staticmethod
    def from_json(data: dict[str, Any]) -> DemoAnnotations:
        return DemoAnnotations(
            segments=[SkillSegment(**s) for s in data["segments"]],
            affording_point_name=data["affording_point"]["name"],
            function_point_name=data["function_point"]["name"],
            affording_point=np.asarray(data["affording_point"]["xyz"], dtype=float),
            function_point=np.asarray(data["function_point"]["xyz"], dtype=float),
        )


@dataclass
class Demo:
    """One demonstration, as arrays over its T control steps (poses are p + wxyz, world frame)."""

    task: str
    control_freq: float
    joint_names: list[str]
    qpos: np.ndarray  #: (T, 9)
    qvel: np.ndarray  #: (T, 9)
    ee_pose: np.ndarray  #: (T, 7)
    gripper_width: np.ndarray  #: (T,) metres between the fingers
    gripper_command: np.ndarray  #: (T,) +1 open, -1 closed (the action's last entry)
    action: np.ndarray  #: (T, 8) joint targets and gripper command
    object_pose: np.ndarray  #: (T, K, 7), K objects
    goal_pose: np.ndarray  #: (T, 7)
    points: np.ndarray  #: (T, N, 3) float32
    point_rgb: np.ndarray  #: (T, N, 3) uint8: camera colour, or the segment's display colour (extra["point_colors"])
    point_segment: np.ndarray  #: (T, N) uint8 (camera.SEGMENT_*)
    annotations: DemoAnnotations | None = None
    mesh: dict[str, Any] = field(default_factory=dict)  #: path, name, identity, keypoints (canonical)
    success: bool | None = None
    seed: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return len(self.qpos)

    @property
    def num_objects(self) -> int:
        return self.object_pose.shape[1]

    def object_matrix(self, step: int, i: int = 0) -> np.ndarray:
        from affordgen_ops.sim.scene import pose_matrix

        return pose_matrix(self.object_pose[step, i, :3], self.object_pose[step, i, 3:])

    def ee_matrix(self, step: int) -> np.ndarray:
        from affordgen_ops.sim.scene import pose_matrix

        return pose_matrix(self.ee_pose[step, :3], self.ee_pose[step, 3:])


# --------------------------------------------------------------------------------------------
# Grasp time from the gripper state
# --------------------------------------------------------------------------------------------


def detect_grasps(
    width: np.ndarray, close_drop: float = CLOSE_DROP_M, empty: float = EMPTY_WIDTH_M
) -> list[tuple[int, int]]:
    """(grasp step, release step) of every closure of the gripper that ends holding something.

    The grasp step is the closing's onset: the last step at which the fingers were still at their open
    width before they closed by more than ``close_drop``. The release step is when they opened again by
    ``close_drop`` from their closed width (``len(width)`` if never). A closure that ends narrower
    than ``empty`` closed on nothing and is skipped.
    """
    w = np.asarray(width, dtype=float).reshape(-1)
    out: list[tuple[int, int]] = []
    t, n = 0, len(w)
    while t < n:
        ref = w[t]
        onset = t
        while t < n and w[t] > ref - close_drop:  # open phase: track the widest recent value
            if w[t] >= ref - ONSET_TOLERANCE_M:
                onset = t
            ref = max(ref, w[t])
            t += 1
        if t >= n:
            break
        closed = w[t]
        while t < n and w[t] < closed + close_drop:
            closed = min(closed, w[t])
            t += 1
        if closed > empty:
            out.append((onset, t))
    return out


def detect_grasp_step(width: np.ndarray) -> int:
    """The first grasp's step; raises ``AffordGenError`` if the gripper never closes on anything."""
    grasps = detect_grasps(width)
    if not grasps:
        raise AffordGenError("the gripper never closes on an object: no grasp time")
    return grasps[0][0]


# --------------------------------------------------------------------------------------------
# Recording from the simulator
# --------------------------------------------------------------------------------------------


class DemoRecorder:
    """Collects a ``Demo`` from an environment, one call per control step (``Runner``'s ``on_step``)."""

    def __init__(self, env, point_cloud: bool = True) -> None:
        self.env = env
        self.point_cloud = point_cloud
        self.rows: dict[str, list[np.ndarray]] = {
            k: []
            for k in (
                "qpos",
                "qvel",
                "ee_pose",
                "gripper_width",
                "gripper_command",
                "action",
                "object_pose",
                "goal_pose",
                "points",
                "point_rgb",
                "point_segment",
            )
        }

    def __call__(self, env, action: np.ndarray) -> None:
        from affordgen_ops.sim.scene import matrix_to_pq

        u = env.unwrapped
        robot = u.agent.robot
        qpos = robot.get_qpos()[0].cpu().numpy().astype(np.float64)
        self.rows["qpos"].append(qpos)
        self.rows["qvel"].append(robot.get_qvel()[0].cpu().numpy().astype(np.float64))
        self.rows["ee_pose"].append(np.concatenate(matrix_to_pq(u.tcp_matrix())))
        self.rows["gripper_width"].append(np.array(qpos[-2] + qpos[-1]))
        self.rows["gripper_command"].append(np.array(float(action[-1])))
        self.rows["action"].append(np.asarray(action, dtype=np.float64))
        self.rows["object_pose"].append(
            np.stack([np.concatenate(matrix_to_pq(u.object_matrix(i))) for i in range(len(u.objects))])
        )
        self.rows["goal_pose"].append(np.concatenate(matrix_to_pq(u.goal_matrix())))
        if self.point_cloud:
            pc = u.workspace_point_cloud()
            self.rows["points"].append(pc.xyz)
            self.rows["point_rgb"].append(pc.rgb)
            self.rows["point_segment"].append(pc.segment)

    def demo(self) -> Demo:
        u = self.env.unwrapped
        if not self.rows["qpos"]:
            raise AffordGenError("nothing was recorded")
        arrays = {}
        for k, rows in self.rows.items():
            if k.startswith("point"):
                arrays[k] = _stack_points(rows, k)
            else:
                arrays[k] = np.stack(rows)
        asset = u.object_asset
        mesh = {
            "path": str(asset.mesh_path),
            "name": asset.name,
            "identity": asset.identity,
            "category": asset.category,
            "keypoints": {k: np.asarray(v).tolist() for k, v in asset.keypoints.items()},
        }
        extra = {"point_colors": "camera" if u.camera_spec.color else "segment", "camera": vars(u.camera_spec)}
        return Demo(
            task=u.TASK,
            control_freq=float(u.control_freq),
            joint_names=[j.get_name() for j in u.agent.robot.get_active_joints()],
            mesh=mesh,
            extra=extra,
            **arrays,
        )


def _stack_points(rows: list[np.ndarray], key: str) -> np.ndarray:
    """Stack per-step point arrays; a frame with fewer points (a sparse view) is padded by repeating its last."""
    if not rows:
        shape = {"points": (0, 0, 3), "point_rgb": (0, 0, 3), "point_segment": (0, 0)}[key]
        return np.zeros(shape, dtype=np.float32 if key == "points" else np.uint8)
    n = max(len(r) for r in rows)
    padded = [r if len(r) == n else np.concatenate([r, np.repeat(r[-1:], n - len(r), axis=0)]) for r in rows]
    return np.stack(padded)


def annotate(demo: Demo, segments_hint: Sequence[tuple[int, int, int]], task: str | None = None) -> DemoAnnotations:
    """Annotations of a recorded demo: grasp times detected from its gripper width, skill segments from
    ``segments_hint`` ((object index, skill start, skill end) per grasp, the annotator's marks), points
    from its mesh's keypoints (the task's affording and function points)."""
    spec = TASKS[task or demo.task]
    grasps = detect_grasps(demo.gripper_width)
    if len(grasps) < len(segments_hint):
        raise AffordGenError(
            f"{len(segments_hint)} skill segments but {len(grasps)} grasps detected in the gripper width"
        )
    segments = [
        SkillSegment(int(i), int(g[0]), int(s), int(e)) for (i, s, e), g in zip(segments_hint, grasps, strict=False)
    ]
    keypoints = demo.mesh.get("keypoints", {})
    missing = [k for k in (spec.affording_point, spec.function_point) if k not in keypoints]
    if missing:
        raise AffordGenError(f"the demo's mesh lacks keypoints {', '.join(missing)}")
    ann = DemoAnnotations(
        segments,
        spec.affording_point,
        spec.function_point,
        np.asarray(keypoints[spec.affording_point], float),
        np.asarray(keypoints[spec.function_point], float),
    )
    check_annotations(Path(demo.mesh.get("path", "demo")), demo, ann)
    return ann


def check_annotations(path: Path, demo: Demo, ann: DemoAnnotations) -> None:
    """Raise ``DemoError`` naming ``path`` if the annotations contradict the demo or each other."""
    n = demo.num_steps
    if not ann.segments:
        raise DemoError(path, "no skill segment")
    for i, seg in enumerate(ann.segments):
        tag = f"segment {i}"
        if not 0 <= seg.object_index < demo.num_objects:
            raise DemoError(
                path, f"{tag}: object index {seg.object_index} but the demo has {demo.num_objects} object(s)"
            )
        if not 0 <= seg.grasp_step < n:
            raise DemoError(path, f"{tag}: grasp step {seg.grasp_step} outside the demo's {n} steps")
        if not seg.grasp_step < seg.skill_start:
            raise DemoError(
                path, f"{tag}: the skill starts at step {seg.skill_start}, not after the grasp at step {seg.grasp_step}"
            )
        if not seg.skill_start < seg.skill_end <= n:
            raise DemoError(
                path,
                f"{tag}: skill segment [{seg.skill_start}, {seg.skill_end}) is empty or runs past the demo's {n} steps",
            )
        if i > 0 and seg.grasp_step < ann.segments[i - 1].skill_end:
            raise DemoError(path, f"{tag}: grasp at step {seg.grasp_step} before the previous skill ends")
    for name, point in (("affording point", ann.affording_point), ("function point", ann.function_point)):
        point = np.asarray(point, dtype=float)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise DemoError(path, f"the {name} must be three finite numbers")
    category = TASKS[demo.task].category
    for name in (ann.affording_point_name, ann.function_point_name):
        if name not in KEYPOINTS[category]:
            raise DemoError(path, f"{name!r} is not a keypoint of a {category} ({', '.join(KEYPOINTS[category])})")


# --------------------------------------------------------------------------------------------
# MCAP
# --------------------------------------------------------------------------------------------

_POINT_FIELDS = (
    ("x", 0, 7),
    ("y", 4, 7),
    ("z", 8, 7),
    ("red", 12, 1),
    ("green", 13, 1),
    ("blue", 14, 1),
    ("segment", 15, 1),
)
_POINT_STRIDE = 16
_COMMAND_SCHEMA = {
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
_ANNOTATION_SCHEMA = {"title": "affordgen.DemoAnnotations", "type": "object"}


def _points_bytes(xyz: np.ndarray, rgb: np.ndarray, seg: np.ndarray) -> bytes:
    rec = np.zeros(
        len(xyz),
        dtype=np.dtype(
            {
                "names": ["x", "y", "z", "r", "g", "b", "s"],
                "formats": ["<f4", "<f4", "<f4", "u1", "u1", "u1", "u1"],
                "offsets": [0, 4, 8, 12, 13, 14, 15],
                "itemsize": _POINT_STRIDE,
            }
        ),
    )
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rec["r"], rec["g"], rec["b"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    rec["s"] = seg
    return rec.tobytes()


def _points_from_bytes(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    raw = np.frombuffer(data, dtype=np.uint8).reshape(-1, _POINT_STRIDE)
    xyz = raw[:, :12].copy().view("<f4").reshape(-1, 3)
    return xyz, raw[:, 12:15].copy(), raw[:, 15].copy()


def _pose_msg(msg, pq: np.ndarray) -> None:
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in pq[:3])
    msg.orientation.w, msg.orientation.x, msg.orientation.y, msg.orientation.z = (float(v) for v in pq[3:])


def _pq(pose) -> np.ndarray:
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


def write_demo(demo: Demo, path: Path) -> Path:
    """Write ``demo`` as one MCAP file (atomically)."""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from mcap.writer import CompressionType, Writer
    from mcap_protobuf.schema import register_schema

    path = Path(path)
    dt_ns = round(1e9 / demo.control_freq)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        writer = Writer(fh, compression=CompressionType.ZSTD)
        writer.start(profile="", library="affordgen")
        channels: dict[str, int] = {}

        def proto_channel(topic: str, cls) -> int:
            if topic not in channels:
                channels[topic] = writer.register_channel(topic, "protobuf", register_schema(writer, cls))
            return channels[topic]

        def json_channel(topic: str, schema: dict) -> int:
            if topic not in channels:
                sid = writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
                channels[topic] = writer.register_channel(topic, "json", sid)
            return channels[topic]

        meta = {
            "schema": SCHEMA,
            "task": demo.task,
            "control_freq": repr(demo.control_freq),
            "num_steps": str(demo.num_steps),
            "num_objects": str(demo.num_objects),
            "joint_names": json.dumps(demo.joint_names),
            "mesh": json.dumps(demo.mesh),
            "success": json.dumps(demo.success),
            "seed": json.dumps(demo.seed),
            "annotations": json.dumps(demo.annotations.to_json() if demo.annotations else None),
            "extra": json.dumps(demo.extra),
        }
        writer.add_metadata(METADATA_NAME, meta)
        if demo.annotations is not None:
            writer.add_message(
                json_channel(TOPICS["annotations"], _ANNOTATION_SCHEMA),
                0,
                json.dumps(demo.annotations.to_json()).encode(),
                0,
            )
        fields = [PackedElementField(name=n, offset=o, type=t) for n, o, t in _POINT_FIELDS]
        for t in range(demo.num_steps):
            stamp = t * dt_ns
            joints = JointStates()
            joints.timestamp.FromNanoseconds(stamp)
            for name, q, v in zip(demo.joint_names, demo.qpos[t], demo.qvel[t], strict=True):
                joints.joints.add(name=name, position=float(q), velocity=float(v))
            writer.add_message(proto_channel(TOPICS["joints"], JointStates), stamp, joints.SerializeToString(), stamp)
            ee = PoseInFrame(frame_id=WORLD_FRAME)
            ee.timestamp.FromNanoseconds(stamp)
            _pose_msg(ee.pose, demo.ee_pose[t])
            writer.add_message(proto_channel(TOPICS["ee"], PoseInFrame), stamp, ee.SerializeToString(), stamp)
            command = {
                "step": t,
                "action": demo.action[t].tolist(),
                "gripper_command": float(demo.gripper_command[t]),
                "gripper_width": float(demo.gripper_width[t]),
            }
            writer.add_message(
                json_channel(TOPICS["command"], _COMMAND_SCHEMA), stamp, json.dumps(command).encode(), stamp
            )
            tf = FrameTransforms()
            named = [("tcp", demo.ee_pose[t]), ("goal", demo.goal_pose[t])]
            named += [(f"object_{i}", demo.object_pose[t, i]) for i in range(demo.num_objects)]
            for child, pq in named:
                tr = tf.transforms.add(parent_frame_id=WORLD_FRAME, child_frame_id=child)
                tr.timestamp.FromNanoseconds(stamp)
                tr.translation.x, tr.translation.y, tr.translation.z = (float(v) for v in pq[:3])
                tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z = (float(v) for v in pq[3:])
            writer.add_message(proto_channel(TOPICS["tf"], FrameTransforms), stamp, tf.SerializeToString(), stamp)
            for i in range(demo.num_objects):
                msg = PoseInFrame(frame_id=WORLD_FRAME)
                msg.timestamp.FromNanoseconds(stamp)
                _pose_msg(msg.pose, demo.object_pose[t, i])
                writer.add_message(proto_channel(object_topic(i), PoseInFrame), stamp, msg.SerializeToString(), stamp)
            goal = PoseInFrame(frame_id=WORLD_FRAME)
            goal.timestamp.FromNanoseconds(stamp)
            _pose_msg(goal.pose, demo.goal_pose[t])
            writer.add_message(proto_channel(TOPICS["goal"], PoseInFrame), stamp, goal.SerializeToString(), stamp)
            if len(demo.points):
                cloud = PointCloud(
                    frame_id=WORLD_FRAME,
                    point_stride=_POINT_STRIDE,
                    fields=fields,
                    data=_points_bytes(demo.points[t], demo.point_rgb[t], demo.point_segment[t]),
                )
                cloud.timestamp.FromNanoseconds(stamp)
                cloud.pose.orientation.w = 1.0
                writer.add_message(proto_channel(TOPICS["points"], PointCloud), stamp, cloud.SerializeToString(), stamp)
        writer.finish()
    return path


def _json_decoder_factory():
    from mcap.decoder import DecoderFactory

    class JsonDecoderFactory(DecoderFactory):
        def decoder_for(self, message_encoding, schema):
            return (lambda data: json.loads(data)) if message_encoding == "json" else None

    return JsonDecoderFactory()


def read_demo(path: Path | str) -> Demo:
    """Read a demonstration written by ``write_demo`` (the one reader every later stage uses)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    path = Path(path)
    if not path.is_file():
        raise DemoError(path, "file does not exist")
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory(), _json_decoder_factory()])
            meta = next((m.metadata for m in reader.iter_metadata() if m.name == METADATA_NAME), None)
            if meta is None:
                raise DemoError(path, f"not an AffordGen demonstration (no '{METADATA_NAME}' metadata)")
            if meta.get("schema") != SCHEMA:
                raise DemoError(path, f"schema {meta.get('schema')!r}, this reader knows {SCHEMA!r}")
            n, k = int(meta["num_steps"]), int(meta["num_objects"])
            joint_names = json.loads(meta["joint_names"])
            qpos = np.zeros((n, len(joint_names)))
            qvel = np.zeros_like(qpos)
            ee = np.zeros((n, 7))
            goal = np.zeros((n, 7))
            objects = np.zeros((n, k, 7))
            action = np.zeros((n, 8))
            width = np.zeros(n)
            command = np.zeros(n)
            points: list = [None] * n
            object_topics = {object_topic(i): i for i in range(k)}
            dt = 1e9 / float(meta["control_freq"])
            for _schema, channel, message, decoded in reader.iter_decoded_messages(
                topics=[
                    TOPICS["joints"],
                    TOPICS["ee"],
                    TOPICS["command"],
                    TOPICS["goal"],
                    TOPICS["points"],
                    *object_topics,
                ]
            ):
                t = round(message.log_time / dt)
                if not 0 <= t < n:
                    raise DemoError(path, f"message on {channel.topic} at step {t}, outside the {n} steps")
                topic = channel.topic
                if topic == TOPICS["joints"]:
                    qpos[t] = [j.position for j in decoded.joints]
                    qvel[t] = [j.velocity for j in decoded.joints]
                elif topic == TOPICS["ee"]:
                    ee[t] = _pq(decoded.pose)
                elif topic == TOPICS["goal"]:
                    goal[t] = _pq(decoded.pose)
                elif topic in object_topics:
                    objects[t, object_topics[topic]] = _pq(decoded.pose)
                elif topic == TOPICS["command"]:
                    cmd = decoded
                    action[t] = cmd["action"]
                    width[t] = cmd["gripper_width"]
                    command[t] = cmd["gripper_command"]
                elif topic == TOPICS["points"]:
                    points[t] = _points_from_bytes(decoded.data)
    except (McapError, struct.error, EOFError, ValueError, KeyError) as exc:
        raise DemoError(path, f"not a readable MCAP demonstration ({type(exc).__name__}: {str(exc)[:80]})") from None
    if any(p is None for p in points) and any(p is not None for p in points):
        raise DemoError(path, "point clouds are missing for some steps")
    if points and points[0] is not None:
        xyz = _stack_points([p[0] for p in points], "points")
        rgb = _stack_points([p[1] for p in points], "point_rgb")
        seg = _stack_points([p[2] for p in points], "point_segment")
    else:
        xyz, rgb, seg = np.zeros((n, 0, 3), np.float32), np.zeros((n, 0, 3), np.uint8), np.zeros((n, 0), np.uint8)
    ann = json.loads(meta["annotations"])
    return Demo(
        task=meta["task"],
        control_freq=float(meta["control_freq"]),
        joint_names=joint_names,
        qpos=qpos,
        qvel=qvel,
        ee_pose=ee,
        gripper_width=width,
        gripper_command=command,
        action=action,
        object_pose=objects,
        goal_pose=goal,
        points=xyz,
        point_rgb=rgb,
        point_segment=seg,
        annotations=DemoAnnotations.from_json(ann) if ann else None,
        mesh=json.loads(meta["mesh"]),
        success=json.loads(meta["success"]),
        seed=json.loads(meta["seed"]),
        extra=json.loads(meta.get("extra", "{}")),
    )


# --------------------------------------------------------------------------------------------
# A user's own demonstration
# --------------------------------------------------------------------------------------------


def read_annotation_file(path: Path) -> dict[str, Any]:
    """A user's annotation file (JSON)::

    {"task": "mug-hang",
     "skill_segments": [[start, end]],            # control steps, half-open; one per grasp
     "affording_point": "handle_grip" | [x, y, z], # keypoint name of the mesh, or canonical-frame point
     "function_point": "handle_hole" | [x, y, z],
     "grasp_steps": [t],                            # optional: checked against the detected ones
     "mesh": "path/to/mesh.obj"}                    # optional for MCAP demos (they name theirs)
    """
    path = Path(path)
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DemoError(path, f"unreadable annotation JSON ({str(exc).splitlines()[0][:100]})") from None
    if not isinstance(data, dict):
        raise DemoError(path, "the annotation file must hold a JSON object")
    if data.get("task") not in TASKS:
        raise DemoError(path, f"'task' must be one of {', '.join(TASKS)}, not {data.get('task')!r}")
    segments = data.get("skill_segments")
    if (
        not isinstance(segments, list)
        or not segments
        or not all(isinstance(s, list) and len(s) == 2 and all(isinstance(v, int) for v in s) for s in segments)
    ):
        raise DemoError(path, "'skill_segments' must be a list of [start, end] control steps")
    for key in ("affording_point", "function_point"):
        if key not in data:
            raise DemoError(path, f"'{key}' is missing (a keypoint name or [x, y, z] in the object's frame)")
    grasps = data.get("grasp_steps")
    if grasps is not None and (not isinstance(grasps, list) or not all(isinstance(g, int) for g in grasps)):
        raise DemoError(path, "'grasp_steps' must be a list of control steps")
    return data


def _resolve_point(path: Path, value: Any, keypoints: dict[str, Any], default_name: str) -> tuple[str, np.ndarray]:
    if isinstance(value, str):
        if value not in keypoints:
            raise DemoError(path, f"keypoint {value!r} is not among the mesh's ({', '.join(keypoints) or 'none'})")
        return value, np.asarray(keypoints[value], dtype=float)
    arr = None
    if isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        arr = np.asarray(value, dtype=float)
    if arr is None or arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise DemoError(path, f"a point must be a keypoint name or three finite numbers, not {value!r}")
    return default_name, arr


def apply_user_annotations(
    demo: Demo, annotation_path: Path, mesh_keypoints: dict[str, Any] | None = None, max_point_offset_m: float = 0.03
) -> Demo:
    """Attach a user's annotations to ``demo``: grasp times detected, the file's segments and points checked."""
    annotation_path = Path(annotation_path)
    data = read_annotation_file(annotation_path)
    if data["task"] != demo.task:
        raise DemoError(annotation_path, f"annotations are for {data['task']}, the demonstration is {demo.task}")
    spec = TASKS[demo.task]
    keypoints = mesh_keypoints if mesh_keypoints is not None else demo.mesh.get("keypoints", {})
    grasps = detect_grasps(demo.gripper_width)
    segments_in = data["skill_segments"]
    if len(grasps) < len(segments_in):
        raise DemoError(
            annotation_path,
            f"{len(segments_in)} skill segment(s) but the gripper closes on an object {len(grasps)} time(s)",
        )
    given = data.get("grasp_steps")
    if given is not None:
        for i, (g, (detected, _)) in enumerate(zip(given, grasps, strict=False)):
            if abs(g - detected) > GRASP_TOLERANCE_STEPS:
                raise DemoError(
                    annotation_path, f"grasp {i} annotated at step {g}, but the gripper closes at step {detected}"
                )
    aff_name, aff = _resolve_point(annotation_path, data["affording_point"], keypoints, spec.affording_point)
    fun_name, fun = _resolve_point(annotation_path, data["function_point"], keypoints, spec.function_point)
    for name, point in ((aff_name, aff), (fun_name, fun)):
        if name in keypoints and np.linalg.norm(point - np.asarray(keypoints[name], float)) > max_point_offset_m:
            raise DemoError(
                annotation_path,
                f"{name} at {np.round(point, 3).tolist()} is "
                f"{np.linalg.norm(point - np.asarray(keypoints[name], float)):.3f} m from the mesh's keypoint",
            )
    segments = [
        SkillSegment(min(i, demo.num_objects - 1), grasps[i][0], int(s), int(e)) for i, (s, e) in enumerate(segments_in)
    ]
    ann = DemoAnnotations(segments, aff_name, fun_name, aff, fun)
    check_annotations(annotation_path, demo, ann)
    demo.annotations = ann
    return demo


def import_demo(demo_path: Path, annotation_path: Path, out_path: Path, object_asset=None) -> Demo:
    """A user's demonstration (our MCAP schema, or a ManiSkill ``.h5`` trajectory) with their annotation file,
    checked and written to ``out_path`` in the schema. ``.h5`` needs the task's ``object_asset`` to replay."""
    demo_path = Path(demo_path)
    if demo_path.suffix.lower() == ".mcap":
        demo = read_demo(demo_path)
    elif demo_path.suffix.lower() in (".h5", ".hdf5"):
        task = read_annotation_file(annotation_path)["task"]
        demo = demo_from_maniskill_h5(demo_path, task, object_asset)
    else:
        raise DemoError(
            demo_path, "a demonstration must be an .mcap in the AffordGen schema or a ManiSkill .h5 trajectory"
        )
    keypoints = None if object_asset is None else {k: np.asarray(v).tolist() for k, v in object_asset.keypoints.items()}
    demo = apply_user_annotations(demo, annotation_path, keypoints)
    write_demo(demo, out_path)
    return demo


def demo_from_maniskill_h5(
    path: Path, task: str, object_asset=None, episode: int = 0, point_cloud: bool = True
) -> Demo:
    """Replay a ManiSkill trajectory file's environment states in the task's environment to get a ``Demo``.

    The file must hold ``traj_<episode>/env_states`` with the ``panda`` articulation and the task's
    ``object_<i>`` actors (what ManiSkill's ``RecordEpisode`` writes from an AffordGen environment), and
    ``traj_<episode>/actions``. Point clouds are rendered from the replayed states.
    """
    import h5py

    from affordgen_ops.sim import make_env

    path = Path(path)
    try:
        fh = h5py.File(path, "r")
    except OSError as exc:
        raise DemoError(path, f"not a readable HDF5 file ({exc})") from None
    with fh:
        key = f"traj_{episode}"
        if key not in fh:
            raise DemoError(path, f"no '{key}' trajectory (has {', '.join(list(fh.keys())[:5]) or 'nothing'})")
        traj = fh[key]
        if "env_states" not in traj or "actions" not in traj:
            raise DemoError(
                path, f"'{key}' lacks env_states or actions (record with RecordEpisode(save_trajectory=True))"
            )
        states = _h5_to_dict(traj["env_states"])
        actions = np.asarray(traj["actions"], dtype=np.float64)
    if "articulations" not in states or "panda" not in states["articulations"]:
        raise DemoError(path, "env_states hold no 'panda' articulation")
    env = make_env(task, object_asset)
    try:
        env.reset(seed=0)
        u = env.unwrapped
        names = [f"object_{i}" for i in range(len(u.objects))]
        missing = [n for n in names if n not in states.get("actors", {})]
        if missing:
            raise DemoError(path, f"env_states hold no actor {', '.join(missing)} of {task}")
        recorder = DemoRecorder(env, point_cloud=point_cloud)
        n = min(len(actions), len(states["articulations"]["panda"]))
        if n == 0:
            raise DemoError(path, "the trajectory is empty")
        for t in range(n):
            u.set_state_dict(_index_state(states, t))
            recorder(env, actions[t])
        return recorder.demo()
    finally:
        env.close()


def _h5_to_dict(group) -> dict:
    import h5py

    return {k: (_h5_to_dict(v) if isinstance(v, h5py.Group) else np.asarray(v)) for k, v in group.items()}


def _index_state(states: dict, t: int) -> dict:
    import torch

    return {
        k: (_index_state(v, t) if isinstance(v, dict) else torch.as_tensor(v[t : t + 1])) for k, v in states.items()
    }
