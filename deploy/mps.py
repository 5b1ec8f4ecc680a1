"""CUDA's Multi-Process Service (MPS) for the processes of one run.

Without MPS, one card time-slices the run's CUDA contexts (two learners, the actor workers, the
evaluator), so their kernels take turns. Under MPS they run side by side. On an H100 that took
the service pipeline from 0.71x to 1.03x the fused loop (benchmarks/RESULTS.md, issue 5).

The control daemon runs in private pipe and log folders. It therefore serves only the processes
started with `client_env()`, and other users of the card keep their own contexts. It changes no
setting of the card (compute mode, clocks, MIG, persistence). It daemonises, so it outlives the
process that started it. `stop()` tells it to quit. `start()` first quits a daemon left behind in
the same folders, for example by a supervisor that was SIGKILLed.
"""

from __future__ import annotations

import hashlib
import os
import pathlib
import shutil
import subprocess
import tempfile
import time

CONTROL = "nvidia-cuda-mps-control"
SOCKET_PATH_MAX = 107  # sun_path holds 108 bytes with the NUL; the daemon's socket is <pipe>/control


class MpsError(RuntimeError):
    pass


def control_binary() -> str | None:
    return shutil.which(CONTROL)


class MpsDaemon:
    """One MPS control daemon under `root`: its log in root/log, its pipe in root/pipe (or, where
    that path is too long for a Unix socket, a folder in the temp dir named after `root`, so that
    a restarted supervisor finds the same one)."""

    def __init__(self, root: pathlib.Path):
        self.root = pathlib.Path(root)
        self.log_directory = self.root / "log"
        pipe = self.root / "pipe"
        if len(str(pipe / "control")) > SOCKET_PATH_MAX:
            digest = hashlib.sha1(str(self.root.resolve()).encode()).hexdigest()[:12]
            pipe = pathlib.Path(tempfile.gettempdir()) / f"pounce-mps-{digest}"
        self.pipe_directory = pipe

    def env(self) -> dict[str, str]:
        """What the daemon and each of its clients need in their environment."""
        return {"CUDA_MPS_PIPE_DIRECTORY": str(self.pipe_directory), "CUDA_MPS_LOG_DIRECTORY": str(self.log_directory)}

    def client_env(self, env: dict[str, str], thread_percentage: int = 0) -> dict[str, str]:
        """`env` for a client process: the daemon's folders and, when `thread_percentage` is set,
        its share of the SMs (read when the client opens its CUDA context)."""
        out = {**env, **self.env()}
        if thread_percentage:
            out["CUDA_MPS_ACTIVE_THREAD_PERCENTAGE"] = str(thread_percentage)
        else:
            out.pop("CUDA_MPS_ACTIVE_THREAD_PERCENTAGE", None)
        return out

    def _control(self, *args: str, command: str | None = None, timeout_s: float = 30.0):
        binary = control_binary()
        if binary is None:
            raise MpsError(f"{CONTROL} is not on PATH (deploy.mps needs the NVIDIA driver's tools)")
        return subprocess.run([binary, *args], input=None if command is None else (command + "\n").encode(),
                              env=dict(os.environ, **self.env()), capture_output=True, timeout=timeout_s)

    def server_list(self) -> list[str] | None:
        """The pids of the daemon's MPS servers, or None when no daemon answers on this pipe (a
        short query; a missing or stale socket does not answer)."""
        if not (self.pipe_directory / "control").exists():
            return None
        try:
            done = self._control(command="get_server_list", timeout_s=10.0)
        except subprocess.TimeoutExpired:
            return None
        return done.stdout.decode(errors="replace").split() if done.returncode == 0 else None

    def running(self) -> bool:
        return self.server_list() is not None

    def start(self, timeout_s: float = 20.0) -> None:
        for folder in (self.pipe_directory, self.log_directory):
            folder.mkdir(parents=True, exist_ok=True)
        if self.running():  # one left behind by an earlier supervisor: start from a clean daemon
            self.stop()
        done = self._control("-d", timeout_s=timeout_s)
        if done.returncode != 0:
            raise MpsError(f"{CONTROL} -d exited with {done.returncode}: "
                           f"{(done.stderr or done.stdout).decode(errors='replace').strip()}{self._log_tail()}")
        # A client that cannot reach the daemon silently runs without MPS, so wait until it answers.
        deadline = time.monotonic() + timeout_s
        while not self.running():
            if time.monotonic() > deadline:
                raise MpsError(f"the MPS daemon did not answer on {self.pipe_directory} in {timeout_s:.0f} s"
                               f"{self._log_tail()}")
            time.sleep(0.2)

    def stop(self, timeout_s: float = 60.0) -> int | None:
        """Tells the daemon to quit (it stops its server once the clients are gone) -> the control
        command's exit status, or None when none was running or it did not answer in time."""
        if not (self.pipe_directory / "control").exists():
            return None
        try:
            done = self._control(command="quit", timeout_s=timeout_s)
        except subprocess.TimeoutExpired:
            return None
        return done.returncode

    def _log_tail(self) -> str:
        log = self.log_directory / "control.log"
        if not log.is_file():
            return ""
        return f"\n--- {log} (end) ---\n" + log.read_text(errors="replace")[-1500:]
