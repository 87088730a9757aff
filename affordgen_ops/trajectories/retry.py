"""No mesh left behind: further poses of a mesh none of whose poses gave a demonstration, or one line why.

A mesh that yields 0 of N gives the policy nothing from its shape, the diversity the method exists to
buy. Some of those meshes fail only at the poses drawn (a far corner out of reach, a yaw whose grasp
slips), so before giving up on a mesh, generation tries it at other poses of its start region: one at a
time, each from a retry seed derived from the run's seed (``retry_seed``: deterministic, never an
evaluation seed, never the run's own poses), until one succeeds or ``retries`` are spent. The retries
are counted apart from the mesh's yield (the yield is the first N poses'), and a mesh that still has no
success gets one line saying why (``why_none``: its commonest failure), which the ``trajectories``
asset puts in its metadata.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from affordgen_ops.conventions import EVALUATION_SEED_OFFSET
from affordgen_ops.trajectories.poses import stable_seed

#: Retries given to a mesh without a success, by default (``affordgen generate`` and the asset).
DEFAULT_RETRIES = 3


def retry_seed(seed: int, attempt: int) -> int:
    """The generation seed of retry ``attempt`` of a run seeded ``seed``: another seed's poses, in the
    generation range (below the evaluation seeds) and the same in every process."""
    return stable_seed("retry", int(seed), int(attempt)) % EVALUATION_SEED_OFFSET


@dataclass
class RetryResult:
    """What the retries of one mesh gave."""

    attempts: int = 0
    successes: int = 0
    seeds: list[int] = field(default_factory=list)  #: the retry seeds tried, in order
    episodes: list[dict[str, Any]] = field(default_factory=list)  #: each retry's episode record
    parquets: list[str] = field(default_factory=list)  #: where each retry was written (if anywhere)
    why: str = ""  #: one line when no retry succeeded either

    def to_json(self) -> dict[str, Any]:
        return {"attempts": self.attempts, "successes": self.successes, "seeds": self.seeds,
                "episodes": self.episodes, "parquets": self.parquets, "why": self.why}


def why_none(episodes: Iterable[Mapping[str, Any]], mesh: str = "") -> str:
    """One line saying why no attempt of a mesh succeeded: how many, and its commonest failures."""
    episodes = list(episodes)
    counts = Counter(f"{e.get('failure_reason') or 'task'}: {e.get('failure_detail') or 'no detail'}"
                     for e in episodes if not e.get("success"))
    if not counts:
        return ""
    common = "; ".join(f"{n} x {what}" for what, n in counts.most_common(2))
    head = f"{mesh}: " if mesh else ""
    return f"{head}no success in {len(episodes)} poses ({common})"


def retry_other_poses(task: str, session, mesh_path: Path, keypoints: Mapping[str, Sequence[float]], seed: int,
                      retries: int = DEFAULT_RETRIES, *, mesh_name: str = "",
                      check_keypoints: Mapping[str, Sequence[float]] | None = None,
                      out_dir: Path | None = None, config=None,
                      earlier: Iterable[Mapping[str, Any]] = ()) -> RetryResult:
    """Up to ``retries`` single poses of the mesh, each drawn from ``retry_seed(seed, k)``, until one
    succeeds. ``session`` is the ``GenerationSession`` the mesh's first poses ran in (or a source, as for
    ``generate_for_mesh``); ``out_dir`` None writes nothing, else ``retry_<k>.parquet`` there. ``earlier``:
    the first run's episode records, so that ``why`` covers every attempt."""
    from affordgen_ops.trajectories.generate import GenerationSession, demos_of, generate_for_mesh

    if not isinstance(session, GenerationSession):  # a source: one environment for every retry
        demos = demos_of(Path(session)) if isinstance(session, (str, Path)) else list(session)
        with GenerationSession(task, demos) as own:
            return retry_other_poses(task, own, mesh_path, keypoints, seed, retries, mesh_name=mesh_name,
                                     check_keypoints=check_keypoints, out_dir=out_dir, config=config,
                                     earlier=earlier)
    result = RetryResult()
    for k in range(retries):
        rseed = retry_seed(seed, k)
        out = None if out_dir is None else Path(out_dir) / f"retry_{k}.parquet"
        summary = generate_for_mesh(task, session, mesh_path, keypoints, 1, rseed, out, mesh_name=mesh_name,
                                    config=config, check_keypoints=check_keypoints)
        result.attempts += summary.attempts
        result.successes += summary.successes
        result.seeds.append(rseed)
        result.episodes += [e.to_json() for e in summary.episodes]
        if out is not None:
            result.parquets.append(str(out))
        if summary.successes:
            break
    if not result.successes:
        result.why = why_none([*earlier, *result.episodes], mesh_name)
    return result




def fold_retries(parquet: Path, retry_parquets: Iterable[Path]) -> int:
    """Append the successful retries to the mesh's ``parquet`` (rows and attempt records), numbered after
    its own episodes, so that the episodes stage renders a rescued mesh's demonstration like any other.
    Returns the episodes added; the file is rewritten atomically.

    The schema is unchanged (``store.SCHEMA``); a folded episode is told apart by its ``seed`` column (the
    retry's seed, ``retry_seed``) and its record's ``retry`` True. The first N poses' rows and records stay
    as they are, and the record's ``summary`` (the yield) is still theirs alone.
    """
    import json

    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from affordgen_ops.storage import atomic_path
    from affordgen_ops.trajectories.store import METADATA_KEY, read_episodes, read_metadata

    record = read_metadata(parquet)
    main = pq.read_table(parquet)
    next_episode = max([int(e["episode"]) for e in record["episodes"]] + [-1]) + 1
    parts, added = [main], []
    for path in retry_parquets:
        extra = pq.read_table(path)
        by_episode = {int(e["episode"]): e for e in read_episodes(path)}
        extra = extra.filter(pc.equal(extra.column("success"), True))
        for episode in sorted(set(extra.column("episode").to_pylist())):
            rows = extra.filter(pc.equal(extra.column("episode"), episode))
            index = rows.schema.get_field_index("episode")
            field = rows.schema.field(index)
            rows = rows.set_column(index, field, pa.array([next_episode] * rows.num_rows, field.type))
            parts.append(rows.cast(main.schema))
            added.append({**by_episode.get(episode, {}), "episode": next_episode, "retry": True,
                          "retry_file": Path(path).name})
            next_episode += 1
    if not added:
        return 0
    record["episodes"] = list(record["episodes"]) + added
    table = pa.concat_tables(parts).unify_dictionaries().combine_chunks()
    table = table.replace_schema_metadata({METADATA_KEY: json.dumps(record).encode()})
    with atomic_path(Path(parquet)) as tmp:
        pq.write_table(table, tmp, compression="zstd", row_group_size=64 * 1024)
    return len(added)
