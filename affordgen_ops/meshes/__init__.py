"""Meshes: loading and validating user files, and procedural generators per category."""

from affordgen_ops.meshes.io import content_hash, load_mesh, validate_mesh

__all__ = ["content_hash", "load_mesh", "validate_mesh"]
