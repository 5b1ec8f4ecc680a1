#!/usr/bin/env python3
"""A stand-in for nvidia-cuda-mps-control on machines without NVIDIA's tools (tests only):
`-d` starts a detached sleeper as "the daemon" and makes $CUDA_MPS_PIPE_DIRECTORY/control; a
command on stdin (get_server_list, quit) answers only while that sleeper lives, as the real
control client fails when no daemon listens. Every call is appended to $FAKE_MPS_CALLS."""

import os
import pathlib
import signal
import subprocess
import sys

pipe = pathlib.Path(os.environ["CUDA_MPS_PIPE_DIRECTORY"])
control, pidfile = pipe / "control", pipe / "fake-daemon.pid"


def record(what):
    with open(os.environ["FAKE_MPS_CALLS"], "a") as f:
        f.write(what + "\n")


def daemon_pid():
    try:
        pid = int(pidfile.read_text())
        state = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return None if state == "Z" else pid  # a killed daemon not yet reaped is gone too
    except (OSError, ValueError):
        return None


if sys.argv[1:] == ["-d"]:
    record("-d")
    if daemon_pid():
        sys.exit("An instance of this daemon is already running")
    sleeper = subprocess.Popen([sys.executable, "-c", "import time\nwhile True: time.sleep(1)"],
                               start_new_session=True, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    pidfile.write_text(str(sleeper.pid))
    control.touch()
    sys.exit(0)
command = sys.stdin.read().strip()
record(command)
pid = daemon_pid()
if pid is None:
    sys.exit("Cannot find MPS control daemon process")
if command == "quit":
    os.kill(pid, signal.SIGTERM)
    control.unlink()
    pidfile.unlink()
elif command == "get_server_list":
    print(pid)
else:
    sys.exit(f"unknown command {command!r}")
