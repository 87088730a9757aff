"""Every entry point of the venv works with nothing sourced: ``.venv/bin/python`` (so pytest), ``affordgen``,
``dagster`` and ``dg`` find the software Vulkan device and the project's DAGSTER_HOME by themselves, through
the start-up hook setup writes into the venv (``affordgen_ops/runtime_env.py``). Each check runs the real
executable under ``env -i`` (an empty environment but PATH), as a new user's fresh shell would."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from affordgen_ops import runtime_env

REPO_ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
CLEAN = ["env", "-i", "PATH=/usr/bin:/bin"]

# The probe setup runs (scripts/setup_vulkan.sh): a red box in front of a camera, and the picture must show it.
PROBE = """
import os, sapien
scene = sapien.Scene()
scene.set_ambient_light([0.6, 0.6, 0.6])
builder = scene.create_actor_builder()
builder.add_box_visual(half_size=[0.1, 0.1, 0.1], material=[1.0, 0.0, 0.0])
builder.build_kinematic(name="box")
camera = scene.add_camera("probe", 64, 64, 1.0, 0.01, 10.0)
camera.set_local_pose(sapien.Pose([-1.0, 0.0, 0.0]))
scene.update_render()
camera.take_picture()
color, position = camera.get_picture("Color"), camera.get_picture("Position")
hit = position[..., 2] < 0
print(int(hit.sum()), float(color[..., 0][hit].mean()), float(color[..., 1][hit].mean()), os.environ["DAGSTER_HOME"])
"""


def _clean_run(args: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run([*CLEAN, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def test_the_hook_is_installed_and_this_process_has_its_environment() -> None:
    """pytest itself runs under the hook: ``make test`` sources nothing."""
    import sysconfig

    hook = Path(sysconfig.get_paths()["purelib"]) / "affordgen_env.pth"
    assert hook.exists(), "scripts/setup.sh writes it: run make setup"
    assert "affordgen_ops.runtime_env" in hook.read_text()
    assert os.environ["DAGSTER_HOME"]
    if runtime_env.ABSOLUTE_ICD.exists():
        assert Path(os.environ["VK_ICD_FILENAMES"]).exists()


@pytest.mark.sim
def test_python_renders_with_nothing_sourced(tmp_path: Path) -> None:
    result = _clean_run([str(BIN / "python"), "-c", PROBE], cwd=tmp_path, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    pixels, red, green, home = result.stdout.split()
    assert int(pixels) > 50 and float(red) > float(green) + 0.3
    assert Path(home) == REPO_ROOT / ".dagster_home"


def test_dagster_and_dg_use_the_project_instance(tmp_path: Path) -> None:
    info = _clean_run([str(BIN / "dagster"), "instance", "info"], cwd=tmp_path, timeout=300)
    assert info.returncode == 0, info.stderr[-2000:]
    assert f"$DAGSTER_HOME: {REPO_ROOT / '.dagster_home'}" in info.stdout
    dg = _clean_run([str(BIN / "dg"), "--version"], cwd=tmp_path, timeout=300)
    assert dg.returncode == 0, dg.stderr[-2000:]


def test_the_code_location_loads_without_the_heavy_libraries() -> None:
    """Every run, step process, daemon and UI reload imports the Definitions first: they import no torch,
    SAPIEN or ManiSkill (loaded by the steps that use them), which keeps a run's start seconds shorter."""
    probe = ("import sys, pipelines.definitions; "
             "print(sorted(m for m in ('torch', 'sapien', 'mani_skill') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", probe], cwd=REPO_ROOT, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.sim
@pytest.mark.slow
def test_cli_records_a_demonstration_in_a_clean_environment(tmp_path: Path) -> None:
    """What failed with ``vk::createInstanceUnique: ErrorIncompatibleDriver`` before: the console script,
    from another directory, with an empty environment."""
    result = _clean_run([str(BIN / "affordgen"), "demo", "record", "--task", "mug-hang", "--episodes", "1",
                         "--seed", "4242", "--no-point-cloud", "--json", "--out", str(tmp_path / "demos")],
                        cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads(result.stdout)
    assert summary["num_episodes"] == 1 and Path(summary["episodes"][0]["demo"]).exists()
