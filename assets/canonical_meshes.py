"""``<category>/canonical_meshes``: every mesh of the library in its category's canonical frame.

One asset per category, partitioned per mesh file. The science is in
``affordgen_ops.canonicalisation``; this module reads the file, calls it, writes the outputs under the
storage root and reports metadata, a preview picture and the mesh-library checks.
"""


import base64

import dagster as dg

from affordgen_ops import canonical_store
from affordgen_ops.conventions import MANIPULATED_CATEGORIES, SIZE_RANGES, source_keys
from affordgen_ops.errors import AffordGenError
from affordgen_ops.versioning import code_version
from assets.partitions import mesh_partitions
from assets.resources import MeshLibrary, StorageRoot

STAGE = "canonical_meshes"
CHECK_WATERTIGHT = "watertight_after_repair"
CHECK_SCALE = "scale_in_range"
CHECK_KEYPOINTS = "keypoints_present"


class CanonicalisationConfig(dg.Config):
    """Run configuration of canonicalisation; the size range overrides the category's default."""

    estimator: str = "geometric"
    size_min_m: float | None = None
    size_max_m: float | None = None


def canonical_asset_key(category: str) -> dg.AssetKey:
    return dg.AssetKey([category, STAGE])


def png_markdown(png: bytes, alt: str) -> dg.MetadataValue:
    """A picture that the Dagster UI shows inline in the asset's metadata."""
    return dg.MetadataValue.md(f"![{alt}](data:image/png;base64,{base64.b64encode(png).decode('ascii')})")


def build_canonical_meshes_asset(category: str) -> dg.AssetsDefinition:
    key = canonical_asset_key(category)
    checks = [
        dg.AssetCheckSpec(CHECK_WATERTIGHT, asset=key, description="The canonical mesh is watertight after repair."),
        dg.AssetCheckSpec(CHECK_SCALE, asset=key, description="The canonical size lies in the category's range."),
        dg.AssetCheckSpec(
            CHECK_KEYPOINTS, asset=key,
            description="Every keypoint of the category is present where a sidecar gives keypoints "
            "(required for a task's source mesh).",
        ),
    ]

    @dg.asset(
        key=key,
        partitions_def=mesh_partitions(category),
        group_name="meshes",
        kinds={"trimesh"},
        code_version=code_version(__name__, "affordgen_ops.canonical_store"),
        check_specs=checks,
        description=f"{category} meshes brought to the canonical frame: pose by PCA and geometric cues, "
        f"metric scale by unit detection. Files under `storage/{STAGE}/{category}/MESH/` (MESH: the partition "
        f"key, from the file name in `data/meshes/{category}/`).",
    )
    def canonical_meshes(
        context: dg.AssetExecutionContext,
        config: CanonicalisationConfig,
        mesh_library: MeshLibrary,
        storage: StorageRoot,
    ) -> dg.MaterializeResult:
        partition = context.partition_key
        try:
            entry = mesh_library.resolve(category, partition)
            context.log.info(f"canonicalising {entry.path} ({category})")
            # canonicalise_entry writes its folder atomically; a shared root gets it published after
            with storage.output_target(STAGE, category, partition) as out_dir:
                output = canonical_store.canonicalise_entry(
                    entry,
                    out_dir,
                    estimator=config.estimator,
                    size_range=(config.size_min_m, config.size_max_m),
                )
        except AffordGenError as exc:
            context.log.error(str(exc))
            raise dg.Failure(description=str(exc), allow_retries=False) from None
        summary = output.summary
        size = SIZE_RANGES[category]
        diagonal = float(summary["bbox_diagonal_m"])
        required = partition in source_keys(category) and category in MANIPULATED_CATEGORIES
        missing = output.missing_keypoints
        check_results = [
            dg.AssetCheckResult(
                check_name=CHECK_WATERTIGHT,
                passed=bool(summary["watertight"]),
                severity=dg.AssetCheckSeverity.WARN,
                metadata={"repaired": bool(summary.get("repaired", False)), "components": int(summary["components"])},
            ),
            dg.AssetCheckResult(
                check_name=CHECK_SCALE,
                passed=size.contains(diagonal, tolerance=0.05),
                metadata={"bbox_diagonal_m": diagonal, "range_m": f"{size.min_m}-{size.max_m}"},
            ),
            dg.AssetCheckResult(
                check_name=CHECK_KEYPOINTS,
                passed=not missing and (output.has_keypoints or not required),
                severity=dg.AssetCheckSeverity.ERROR if required else dg.AssetCheckSeverity.WARN,
                metadata={
                    "has_sidecar_keypoints": output.has_keypoints,
                    "missing": ", ".join(missing) or "none",
                    "source_mesh": required,
                },
            ),
        ]
        return dg.MaterializeResult(
            metadata={
                "source_file": dg.MetadataValue.path(str(entry.path)),
                "canonical_mesh": dg.MetadataValue.path(storage.location(STAGE, category, partition,
                                                                         output.mesh_path.name)),
                "content_hash": output.content_hash,
                "unit": str(summary.get("unit", "")),
                "scale": float(summary["scale"]),
                "bbox_diagonal_m": diagonal,
                "faces": int(summary["faces"]),
                "components": int(summary["components"]),
                "watertight": bool(summary["watertight"]),
                "confidence": float(summary.get("confidence", 0.0)),
                "raw_to_canonical": dg.MetadataValue.json(summary["raw_to_canonical"]),
                "preview": png_markdown(output.preview_png, f"{category}/{partition}"),
            },
            check_results=check_results,
            data_version=dg.DataVersion(output.content_hash[:16]),
        )

    return canonical_meshes
