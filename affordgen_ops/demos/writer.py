"""Writing a demonstration as one MCAP file, atomically, with Foxglove's protobuf schemas where they fit so that
it opens in Foxglove's 3D panel.
"""

from __future__ import annotations

import json
from pathlib import Path

from affordgen_ops.demos.data import Demo
from affordgen_ops.demos.schema import (
    ANNOTATION_SCHEMA,
    COMMAND_SCHEMA,
    METADATA_NAME,
    POINT_FIELDS,
    POINT_STRIDE,
    SCHEMA,
    TOPICS,
    WORLD_FRAME,
    fill_pose,
    object_topic,
    points_to_bytes,
)
from affordgen_ops.storage import atomic_path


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
                json_channel(TOPICS["annotations"], ANNOTATION_SCHEMA),
                0,
                json.dumps(demo.annotations.to_json()).encode(),
                0,
            )
        fields = [PackedElementField(name=n, offset=o, type=t) for n, o, t in POINT_FIELDS]
        for t in range(demo.num_steps):
            stamp = t * dt_ns
            joints = JointStates()
            joints.timestamp.FromNanoseconds(stamp)
            for name, q, v in zip(demo.joint_names, demo.qpos[t], demo.qvel[t], strict=True):
                joints.joints.add(name=name, position=float(q), velocity=float(v))
            writer.add_message(proto_channel(TOPICS["joints"], JointStates), stamp, joints.SerializeToString(), stamp)
            ee = PoseInFrame(frame_id=WORLD_FRAME)
            ee.timestamp.FromNanoseconds(stamp)
            fill_pose(ee.pose, demo.ee_pose[t])
            writer.add_message(proto_channel(TOPICS["ee"], PoseInFrame), stamp, ee.SerializeToString(), stamp)
            command = {
                "step": t,
                "action": demo.action[t].tolist(),
                "gripper_command": float(demo.gripper_command[t]),
                "gripper_width": float(demo.gripper_width[t]),
            }
            writer.add_message(
                json_channel(TOPICS["command"], COMMAND_SCHEMA), stamp, json.dumps(command).encode(), stamp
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
                fill_pose(msg.pose, demo.object_pose[t, i])
                writer.add_message(proto_channel(object_topic(i), PoseInFrame), stamp, msg.SerializeToString(), stamp)
            goal = PoseInFrame(frame_id=WORLD_FRAME)
            goal.timestamp.FromNanoseconds(stamp)
            fill_pose(goal.pose, demo.goal_pose[t])
            writer.add_message(proto_channel(TOPICS["goal"], PoseInFrame), stamp, goal.SerializeToString(), stamp)
            if len(demo.points):
                cloud = PointCloud(
                    frame_id=WORLD_FRAME,
                    point_stride=POINT_STRIDE,
                    fields=fields,
                    data=points_to_bytes(demo.points[t], demo.point_rgb[t], demo.point_segment[t]),
                )
                cloud.timestamp.FromNanoseconds(stamp)
                cloud.pose.orientation.w = 1.0
                writer.add_message(proto_channel(TOPICS["points"], PointCloud), stamp, cloud.SerializeToString(), stamp)
        writer.finish()
    return path
