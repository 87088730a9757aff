"""The picture a person checks a transfer by: source above, target below, keypoints marked."""

from __future__ import annotations

import io
from collections.abc import Mapping

import numpy as np
import trimesh


def correspondence_png(source_mesh: trimesh.Trimesh, source_keypoints: Mapping[str, np.ndarray],
                       target_mesh: trimesh.Trimesh, target_keypoints: Mapping[str, np.ndarray],
                       title: str = "") -> bytes:
    """PNG of the source (top row) and the target (bottom row) in their canonical frames, keypoints marked."""
    from PIL import Image

    from affordgen_ops.previews import render_views_png

    top = Image.open(io.BytesIO(render_views_png(source_mesh, dict(source_keypoints), title=f"source {title}".strip())))
    bottom = Image.open(io.BytesIO(render_views_png(target_mesh, dict(target_keypoints),
                                                    title=f"target {title}".strip())))
    width = max(top.width, bottom.width)
    canvas = Image.new("RGB", (width, top.height + bottom.height), "white")
    canvas.paste(top.convert("RGB"), (0, 0))
    canvas.paste(bottom.convert("RGB"), (0, top.height))
    buffer = io.BytesIO()
    canvas.save(buffer, format="PNG")
    return buffer.getvalue()
