"""Reading a demonstration back: ``read_demo`` is the one function later stages read demonstrations with, and
a file it cannot use is refused in one line naming it.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from affordgen_ops.demos.data import Demo, DemoAnnotations, DemoError, stack_points
from affordgen_ops.demos.schema import METADATA_NAME, SCHEMA, TOPICS, object_topic, points_from_bytes, pose_to_pq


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
                    ee[t] = pose_to_pq(decoded.pose)
                elif topic == TOPICS["goal"]:
                    goal[t] = pose_to_pq(decoded.pose)
                elif topic in object_topics:
                    objects[t, object_topics[topic]] = pose_to_pq(decoded.pose)
                elif topic == TOPICS["command"]:
                    cmd = decoded
                    action[t] = cmd["action"]
                    width[t] = cmd["gripper_width"]
                    command[t] = cmd["gripper_command"]
                elif topic == TOPICS["points"]:
                    points[t] = points_from_bytes(decoded.data)
    except (McapError, struct.error, EOFError, ValueError, KeyError) as exc:
        raise DemoError(path, f"not a readable MCAP demonstration ({type(exc).__name__}: {str(exc)[:80]})") from None
    if any(p is None for p in points) and any(p is not None for p in points):
        raise DemoError(path, "point clouds are missing for some steps")
    if points and points[0] is not None:
        xyz = stack_points([p[0] for p in points], "points")
        rgb = stack_points([p[1] for p in points], "point_rgb")
        seg = stack_points([p[2] for p in points], "point_segment")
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
