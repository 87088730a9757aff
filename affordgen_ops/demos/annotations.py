"""A demonstration's annotations (grasp times, skill segments, affording and function points), made from the
annotator's marks or read from a user's annotation file, and checked against the demonstration before use.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from affordgen_ops.conventions import KEYPOINTS, TASKS
from affordgen_ops.demos.data import Demo, DemoAnnotations, DemoError, SkillSegment
from affordgen_ops.demos.grasps import detect_grasps
from affordgen_ops.errors import AffordGenError

#: How far (control steps) a user's own grasp time may differ from the detected one.
GRASP_TOLERANCE_STEPS = 5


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
