"""deploy.mps: the supervisor runs a GPU profile's services under the run's own CUDA MPS daemon,
and the daemon quits on the way out, also when the supervisor was SIGKILLed.

This machine has no NVIDIA tools, so `nvidia-cuda-mps-control` and `nvidia-smi` are stand-ins
on PATH (fake_mps_control.py). The wiring under test is ours: which processes get the daemon's
folders and which get an SM cap, and when the daemon is started and told to quit. The real
daemon's effect on throughput is measured on a card (benchmarks/RESULTS.md, issue 5).
"""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from deploy.mps import SOCKET_PATH_MAX, MpsDaemon, MpsError
from deploy.profile import load_deploy, read_profile, resolve
from deploy.supervisor import Supervisor, check_devices
from tests.league_db.conftest import ROOT, free_port

FAKE = pathlib.Path(__file__).with_name("fake_mps_control.py")


@pytest.fixture
def fake_tools(tmp_path, monkeypatch):
    """PATH with a stand-in MPS control and an nvidia-smi that lists one card -> the calls log."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "nvidia-cuda-mps-control").symlink_to(FAKE)
    smi = bin_dir / "nvidia-smi"
    smi.write_text('#!/bin/sh\necho "GPU 0: Stand-in (UUID: GPU-0)"\n')
    smi.chmod(0o755)
    calls = tmp_path / "mps-calls.log"
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("FAKE_MPS_CALLS", str(calls))
    return calls


def calls(log: pathlib.Path) -> list[str]:
    return log.read_text().split() if log.is_file() else []


def test_the_daemon_starts_answers_quits_and_a_left_behind_one_is_replaced(tmp_path, fake_tools):
    daemon = MpsDaemon(tmp_path / "mps")
    assert not daemon.running() and daemon.stop() is None  # nothing to quit yet
    daemon.start()
    assert daemon.running() and calls(fake_tools)[0] == "-d"
    assert daemon.server_list() == [(daemon.pipe_directory / "fake-daemon.pid").read_text()]
    # A supervisor killed without quitting left this one running: the next start quits it first.
    MpsDaemon(tmp_path / "mps").start()
    assert calls(fake_tools)[-3:] == ["quit", "-d", "get_server_list"] and daemon.running()
    assert daemon.stop() == 0 and not daemon.running()
    assert daemon.stop() is None
    # A daemon that died without cleaning up leaves a socket that does not answer: not running.
    daemon.start()
    os.kill(int((daemon.pipe_directory / "fake-daemon.pid").read_text()), signal.SIGKILL)
    time.sleep(0.2)
    assert not daemon.running()
    daemon.start()
    assert daemon.running() and daemon.stop() == 0


def test_a_pipe_folder_too_long_for_a_unix_socket_moves_to_a_short_stable_one(tmp_path):
    deep = tmp_path / ("x" * 60) / ("y" * 60) / "mps"
    daemon = MpsDaemon(deep)
    assert len(str(daemon.pipe_directory / "control")) <= SOCKET_PATH_MAX
    assert daemon.pipe_directory == MpsDaemon(deep).pipe_directory  # a restart finds the same daemon
    assert daemon.log_directory == deep / "log"
    assert MpsDaemon(tmp_path / "mps").pipe_directory == tmp_path / "mps" / "pipe"


def test_without_the_control_binary_the_error_says_what_is_missing(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))  # nothing on it
    with pytest.raises(MpsError, match="nvidia-cuda-mps-control is not on PATH"):
        MpsDaemon(tmp_path / "mps").start()


def profile_text(tmp: pathlib.Path, endpoint: str, services=("league_db",), extra="") -> str:
    return f"""
[run]
name = "mps"
[deploy]
services = {json.dumps(list(services))}
platform = "gpu"
run_dir = "{tmp}/run"
mps = true
stop_timeout_s = 20.0
[deploy.mps_thread_percentage]
actor_pool = 80
[league_db]
db_url = "sqlite:///{tmp}/league.sqlite"
blob_dir = "{tmp}/blobs"
endpoint = "{endpoint}"
[zenoh]
connect = ["{endpoint}"]
{extra}"""


def test_each_service_gets_the_daemon_folders_and_only_its_own_sm_cap(tmp_path, fake_tools):
    path = tmp_path / "p.toml"
    path.write_text(profile_text(tmp_path, "tcp/127.0.0.1:7447"))
    sections = load_deploy(read_profile(path))
    supervisor = Supervisor(path, sections, ("league_db",))
    pipe = str(tmp_path / "run" / "mps" / "pipe")
    actors, learner = supervisor.env_for("actor_pool"), supervisor.env_for("learner_prey")
    assert actors["CUDA_MPS_PIPE_DIRECTORY"] == learner["CUDA_MPS_PIPE_DIRECTORY"] == pipe
    assert actors["CUDA_MPS_ACTIVE_THREAD_PERCENTAGE"] == "80"
    assert "CUDA_MPS_ACTIVE_THREAD_PERCENTAGE" not in learner
    assert learner["JAX_PLATFORMS"] == "cuda" and supervisor.env_for("dashboard")["JAX_PLATFORMS"] == "cpu"
    assert check_devices(sections, cards=1) is None
    # without MPS nothing of it reaches the services
    plain = load_deploy(read_profile(resolve("gpu")) | {"deploy": {"platform": "gpu", "mps": False}})
    assert "CUDA_MPS_PIPE_DIRECTORY" not in Supervisor(path, plain, ("league_db",)).env_for("actor_pool")


def test_a_profile_asking_for_mps_without_the_tools_is_refused_before_anything_starts(tmp_path, monkeypatch):
    path = tmp_path / "p.toml"
    path.write_text(profile_text(tmp_path, "tcp/127.0.0.1:7447"))
    monkeypatch.setenv("PATH", os.path.dirname(sys.executable))
    problem = check_devices(load_deploy(read_profile(path)), cards=1)
    assert "nvidia-cuda-mps-control is not on PATH" in problem


def _wait(predicate, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    pytest.fail(f"timed out waiting for {what}")


def _environ(pid: int) -> dict[str, str]:
    pairs = (item.split("=", 1) for item in pathlib.Path(f"/proc/{pid}/environ").read_text().split("\0") if "=" in item)
    return dict(pairs)


def test_the_supervisor_brings_the_daemon_up_first_and_quits_it_on_down_even_after_sigkill(tmp_path, fake_tools):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "p.toml"
    path.write_text(profile_text(tmp_path, endpoint))
    run_file = tmp_path / "run" / "run.json"
    daemon = MpsDaemon(tmp_path / "run" / "mps")

    def deploy(*args):
        return subprocess.run([sys.executable, "-m", "deploy.supervisor", *args, "--profile", str(path)], cwd=ROOT,
                              capture_output=True, text=True, timeout=180)

    for how in ("down", "sigkill, then down"):
        up = deploy("up", "--detach")
        assert up.returncode == 0, up.stderr + up.stdout
        state = json.loads(run_file.read_text())
        assert state["mps"]["pipe_directory"] == str(daemon.pipe_directory) and daemon.running()
        # league_db is a client: it got the folders (and no SM cap, which is the actors')
        env = _environ(state["services"]["league_db"]["pid"])
        assert env["CUDA_MPS_PIPE_DIRECTORY"] == str(daemon.pipe_directory)
        assert "CUDA_MPS_ACTIVE_THREAD_PERCENTAGE" not in env
        assert calls(fake_tools).count("-d") == (1 if how == "down" else 2)
        if how != "down":
            os.kill(state["supervisor_pid"], signal.SIGKILL)
            _wait(lambda: not os.path.exists(f"/proc/{state['supervisor_pid']}/status")
                  or "zombie" in pathlib.Path(f"/proc/{state['supervisor_pid']}/status").read_text(), 10, "the kill")
            assert daemon.running()  # the daemon outlives a killed supervisor ...
        down = deploy("down")
        assert down.returncode == 0, down.stderr
        assert not daemon.running()  # ... and down quits it either way
        if how != "down":
            assert "quit the MPS daemon the supervisor left (0)" in down.stderr
        else:
            assert "MPS daemon quit (0)" in (tmp_path / "run" / "logs" / "supervisor.log").read_text()
    assert calls(fake_tools).count("quit") == 2
