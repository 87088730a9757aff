"""A user's own demonstration brought into the schema: an MCAP file in it, or a ManiSkill ``.h5`` trajectory
replayed in the task's environment, each with the user's annotation file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from affordgen_ops.demos.annotations import apply_user_annotations, read_annotation_file
from affordgen_ops.demos.data import Demo, DemoError
from affordgen_ops.demos.reader import read_demo
from affordgen_ops.demos.recorder import DemoRecorder
from affordgen_ops.demos.writer import write_demo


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
