"""The wheel sets a device call carries (benchmarks/gpu_wheels.py) take their versions from
constraints.txt, so the card runs what the pins say."""

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))

import gpu_wheels  # noqa: E402


def test_every_set_is_pinned_and_each_larger_set_holds_the_smaller():
    pinned = gpu_wheels.pins()
    for name in gpu_wheels.SETS:
        reqs = gpu_wheels.requirements(name, pinned)
        assert all("==" in r for r in reqs)
    assert "mujoco-mjx==3.17.0" in gpu_wheels.requirements("sim", pinned)
    assert set(gpu_wheels.SIM) <= set(gpu_wheels.TRAIN)
    assert set(gpu_wheels.SIM) | {"tensorboardX"} <= set(gpu_wheels.LEAGUE)


def test_the_league_set_leaves_pyopengl_out_because_nothing_on_the_card_needs_it():
    # The service stack never renders, and mujoco (with mjx and brax) imports with OpenGL absent:
    # that is what lets the league's state ride in one call beside the wheels.
    assert "PyOpenGL" not in gpu_wheels.LEAGUE
    blocked = "import sys; sys.modules['OpenGL'] = None; import mujoco, mujoco.mjx, brax; print(mujoco.__version__)"
    done = subprocess.run([sys.executable, "-c", blocked], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-1] == "4.0.1"  # (mjx prints that warp is absent first)


def test_a_package_without_a_pin_is_named(tmp_path):
    constraints = tmp_path / "constraints.txt"
    constraints.write_text("mujoco==4.0.1\n# a comment\nbrax==0.14.2\n")
    with pytest.raises(SystemExit, match="mujoco-core"):
        gpu_wheels.requirements("sim", gpu_wheels.pins(constraints))


def test_a_folder_with_another_version_is_not_complete(tmp_path):
    reqs = ["mujoco==4.0.1", "mujoco-core==4.0.1"]
    (tmp_path / "mujoco-4.0.1-py3-none-any.whl").write_bytes(b"")
    assert not gpu_wheels.is_complete(tmp_path, reqs)  # mujoco-core missing
    (tmp_path / "mujoco_core-4.0.0-cp312-cp312-manylinux_2_28_x86_64.whl").write_bytes(b"")
    assert not gpu_wheels.is_complete(tmp_path, reqs)  # the wrong version
    (tmp_path / "mujoco_core-4.0.0-cp312-cp312-manylinux_2_28_x86_64.whl").rename(
        tmp_path / "mujoco_core-4.0.1-cp312-cp312-manylinux_2_28_x86_64.whl")
    assert gpu_wheels.is_complete(tmp_path, reqs)
