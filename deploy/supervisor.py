"""`deploy/up`, `deploy/status`, `deploy/down`: start, watch and stop a whole run from a profile.

`up` validates the profile (in a child process: see deploy/profile.py), then starts the
profile's services in order, the hub (league_db, the Zenoh router) first, each as
`pounce service ...` with its log appended to `<run_dir>/logs/<service>.log`, and supervises
them: a process that exits is restarted after a backoff (doubling from backoff_initial_s to
backoff_max_s while it keeps dying young) and its restarts are counted. The run file
`<run_dir>/run.json` (written atomically on every change) holds the supervisor's pid, the
endpoints, and each service's pid, state, restarts and last exit. SIGTERM or SIGINT stops the
services in reverse order (SIGTERM, then SIGKILL after stop_timeout_s), so Zenoh sessions close
and files are finished. With `deploy.mps` the supervisor starts CUDA's MPS control daemon
(deploy/mps.py) in `<run_dir>/mps` before the services and quits it after them; `down` quits it
too when the supervisor had been killed. `up` on a run that exists resumes it: every service
picks up its own state (league_db its database, the learners their checkpoints, the evaluator
its round).

A small supervisor of our own rather than supervisord: the process list, per-process
environment (platform, memory fraction, visible cards) and restart counts come from the typed
profile, status is our JSON run file, and it adds no dependency. The supervisor imports neither
JAX nor Zenoh, so starting children from it is safe; children get POUNCE_PARENT_PID and stop
when the supervisor dies, even by SIGKILL.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
from typing import Any

from deploy.mps import MpsDaemon, MpsError, control_binary
from deploy.profile import (
    ROOT,
    START_ORDER,
    DeployConfig,
    DeploySections,
    learner_sets,
    load_deploy,
    read_profile,
    resolve,
    run_dir,
)
from services.common.config import ConfigError
from services.common.files import write_atomic
from services.common.progress import milestones


def service_env(cfg: DeployConfig, name: str, base) -> dict[str, str]:
    """A service process's environment on either engine: platform, compilation cache, memory
    fraction, and POUNCE_PARENT_PID (it stops when this process, its parent, dies)."""
    env = dict(base, PYTHONUNBUFFERED="1", POUNCE_PARENT_PID=str(os.getpid()))
    # The dashboard only draws: it builds its MuJoCo model on the CPU and takes no card memory.
    env["JAX_PLATFORMS"] = "cpu" if cfg.platform == "cpu" or name == "dashboard" else "cuda"
    cache = pathlib.Path(cfg.compilation_cache)
    env["JAX_COMPILATION_CACHE_DIR"] = str(cache if cache.is_absolute() else ROOT / cache)
    fraction = cfg.memory_fraction.of(name)
    if fraction:
        env["XLA_PYTHON_CLIENT_MEM_FRACTION"] = str(fraction)
    return env


def service_command(name: str, profile: pathlib.Path, run: str) -> list[str]:
    base = [sys.executable, "-m", "services.cli"]
    if name == "league_db":
        return [*base, "service", "league-db", "--config", str(profile)]
    if name.startswith("learner_"):
        return [*base, "service", "learner", "--role", name.split("_", 1)[1], "--config", str(profile), "--run", run,
                *learner_sets(profile)]
    if name == "actor_pool":
        return [*base, "service", "actor-pool", "--config", str(profile), "--run", run]
    if name == "evaluator":
        return [*base, "service", "evaluator", "--config", str(profile), "--run", run]
    if name == "dashboard":
        return [*base, "dashboard", "--config", str(profile), "--run", run]
    raise ValueError(f"unknown service {name!r}")


@dataclasses.dataclass
class Managed:
    name: str
    proc: subprocess.Popen | None = None
    started: float = 0.0
    restarts: int = 0
    failures: int = 0  # consecutive young deaths
    next_start: float = 0.0
    last_exit: int | None = None
    state: str = "starting"


class Supervisor:
    def __init__(self, profile: pathlib.Path, sections: DeploySections, services: tuple[str, ...]):
        self.profile, self.sections, self.cfg = profile, sections, sections.deploy
        self.run = sections.run.name
        self.dir = run_dir(sections)
        self.logs = self.dir / "logs"
        self.services = sorted(services, key=START_ORDER.__getitem__)
        self.managed = {name: Managed(name) for name in self.services}
        self.dashboard_url = sections.dashboard.viewer_url if "dashboard" in self.services else None
        self.tails = {name: LogTail(self.log_path(name)) for name in self.services}
        self._dashboard_shown_pid = None  # the dashboard process whose URL was last announced
        self.stopping = False
        self.started = time.time()
        self.endpoints = self._endpoints()  # read once: the profile does not change under a running supervisor
        self.mps = MpsDaemon(self.dir / "mps") if self.cfg.mps else None

    def log_path(self, name: str) -> pathlib.Path:
        """A service's log (rotated copies beside it: <name>.log.1, .2, ...)."""
        return self.logs / f"{name}.log"

    # --- processes ---

    def env_for(self, name: str) -> dict[str, str]:
        env = service_env(self.cfg, name, os.environ)
        devices = self.cfg.devices.of(name)
        if devices:
            env["CUDA_VISIBLE_DEVICES"] = devices
        if self.mps is not None:
            env = self.mps.client_env(env, self.cfg.mps_thread_percentage.of(name))
        return env

    def start(self, m: Managed):
        log = open(self.log_path(m.name), "ab")
        log.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} start #{m.restarts + 1} of {m.name}\n".encode())
        log.flush()
        m.proc = subprocess.Popen(service_command(m.name, self.profile, self.run), cwd=ROOT, env=self.env_for(m.name),
                                  stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        log.close()  # the child holds its own descriptor
        m.started, m.state = time.time(), "running"
        self.say(f"{m.name} started (pid {m.proc.pid})" + (f", restart {m.restarts}" if m.restarts else ""))

    def reap(self, m: Managed, now: float):
        code = m.proc.poll()
        if code is None:
            return False
        lived = now - m.started
        m.last_exit, m.proc = code, None
        if self.stopping:
            m.state = "stopped"
            return True
        m.failures = m.failures + 1 if lived < self.cfg.stable_after_s else 1
        delay = min(self.cfg.backoff_max_s, self.cfg.backoff_initial_s * 2 ** (m.failures - 1))
        m.restarts += 1
        m.next_start, m.state = time.monotonic() + delay, "backoff"
        self.say(f"{m.name} exited with {code} after {lived:.1f} s; restarting in {delay:.1f} s")
        return True

    # --- the run file ---

    def write_run_file(self, state: str):
        body = {
            "run": self.run, "profile": str(self.profile), "state": state, "supervisor_pid": os.getpid(),
            "started": self.started, "updated": time.time(), "run_dir": str(self.dir),
            "endpoints": self.endpoints, "dashboard_url": self.dashboard_url,
            "mps": {"pipe_directory": str(self.mps.pipe_directory), "root": str(self.mps.root)} if self.mps else None,
            "services": {
                m.name: {"pid": m.proc.pid if m.proc else None, "state": m.state, "restarts": m.restarts,
                         "started": m.started, "last_exit": m.last_exit, "log": str(self.log_path(m.name))}
                for m in self.managed.values()
            },
        }
        write_atomic(self.dir / "run.json", json.dumps(body, indent=1).encode())

    def _endpoints(self) -> dict[str, Any]:
        return {"league_db": self.sections.league_db.endpoint, "zenoh_connect": list(self.sections.zenoh.connect)}

    def say(self, text: str):
        print(f"{time.strftime('%H:%M:%S')} pounce[{self.run}] {text}", flush=True)

    # --- the loop ---

    def serve(self) -> int:
        self.logs.mkdir(parents=True, exist_ok=True)
        previous = _read_run_file(self.dir)
        if previous and _alive(previous.get("supervisor_pid")) and previous["supervisor_pid"] != os.getpid():
            print(f"pounce: run {self.run!r} is already up (supervisor pid {previous['supervisor_pid']}); "
                  "deploy/down first", file=sys.stderr)
            return 1
        if previous:
            self.say(f"resuming run {self.run!r} (its services pick up their own state)")
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        if self.mps is not None:
            try:
                self.mps.start()
            except (MpsError, OSError, subprocess.TimeoutExpired) as err:
                print(f"pounce: could not start CUDA MPS: {err}", file=sys.stderr)
                return 1
            self.say(f"MPS daemon up (pipe {self.mps.pipe_directory})")
        for m in self.managed.values():
            self.start(m)
            if m.name == "league_db":
                time.sleep(1.0)  # its listening socket, before the others dial it
        self.write_run_file("up")
        last_summary = next_rotation = time.monotonic()
        while not self.stopping:
            changed = False
            now_wall, now = time.time(), time.monotonic()
            for m in self.managed.values():
                if m.proc is not None:
                    changed |= self.reap(m, now_wall)
                elif m.state == "backoff" and now >= m.next_start:
                    self.start(m)
                    changed = True
            if changed:
                self.write_run_file("up")
            self._announce_dashboard()
            for name, tail in self.tails.items():  # the services' warm-up milestones, as they come
                for line in milestones(tail.read_new()):
                    self.say(f"{name}: {line}")
            if now >= next_rotation:
                next_rotation = now + 10.0
                for m in self.managed.values():
                    rotate_log(self.log_path(m.name), self.cfg.log_max_mb, self.cfg.log_backups)
            if now - last_summary >= self.cfg.status_every_s:
                last_summary = now
                self.say("  ".join(f"{m.name}:{m.state}({m.restarts})" for m in self.managed.values()))
            time.sleep(0.1)
        self.shutdown()
        return 0

    def _announce_dashboard(self):
        """Says the viewer's URL once per dashboard start, when its web port accepts connections."""
        m = self.managed.get("dashboard")
        if m is None or m.proc is None or m.proc.pid == self._dashboard_shown_pid:
            return
        if _listening(self.sections.dashboard.web_port):
            self._dashboard_shown_pid = m.proc.pid
            self.say(f"dashboard up: open {self.dashboard_url}")

    def _on_signal(self, *_):
        self.stopping = True

    def shutdown(self):
        self.say("stopping")
        self.write_run_file("stopping")
        for m in reversed(list(self.managed.values())):  # the hub last
            if m.proc is None:
                m.state = "stopped"
                continue
            m.proc.send_signal(signal.SIGTERM)
            try:
                m.proc.wait(timeout=self.cfg.stop_timeout_s)
            except subprocess.TimeoutExpired:
                self.say(f"{m.name} did not stop in {self.cfg.stop_timeout_s} s: SIGKILL")
                m.proc.kill()
                m.proc.wait()
            m.last_exit, m.proc, m.state = m.proc.returncode, None, "stopped"
            self.say(f"{m.name} stopped ({m.last_exit})")
        if self.mps is not None:  # after its clients, so the daemon can stop its server
            self.say(f"MPS daemon quit ({self.mps.stop()})")
        self.write_run_file("stopped")
        self.say("down")


class LogTail:
    """The whole lines appended to a log since the last look (a rotated, emptied log is read
    from its start again)."""

    def __init__(self, path: pathlib.Path):
        # From the log's end: what earlier runs wrote there is old news.
        self.path, self.partial = path, b""
        self.offset = path.stat().st_size if path.is_file() else 0

    def read_new(self, limit: int = 1 << 20) -> str:
        try:
            size = self.path.stat().st_size
        except FileNotFoundError:
            return ""
        if size < self.offset:
            self.offset, self.partial = 0, b""
        if size == self.offset:
            return ""
        with open(self.path, "rb") as f:
            f.seek(self.offset)
            chunk = f.read(min(limit, size - self.offset))
        self.offset += len(chunk)
        data = self.partial + chunk
        whole, _, self.partial = data.rpartition(b"\n")
        return whole.decode(errors="replace")


def rotate_log(path: pathlib.Path, max_mb: float, backups: int) -> bool:
    """Copy-and-truncate rotation of a log a running child appends to (its descriptor is opened
    with O_APPEND, so after the truncation it writes from the start of the emptied file): the
    child needs no signal and loses nothing but what it writes during the copy. Written by hand
    because logging's RotatingFileHandler rotates only a file its own process writes."""
    if not max_mb or not path.is_file() or path.stat().st_size <= max_mb * 1e6:
        return False
    for k in range(backups - 1, 0, -1):
        older = path.with_name(f"{path.name}.{k}")
        if older.exists():
            os.replace(older, path.with_name(f"{path.name}.{k + 1}"))
    with open(path, "rb") as src, open(path.with_name(f"{path.name}.1"), "wb") as dst:
        shutil.copyfileobj(src, dst)
    os.truncate(path, 0)
    return True


def _listening(port: int, host: str = "127.0.0.1") -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=0.05):
            return True
    except OSError:
        return False


def _read_run_file(directory: pathlib.Path) -> dict[str, Any] | None:
    path = directory / "run.json"
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def _alive(pid) -> bool:
    if not pid:
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie child of ours counts as dead
    try:
        with open(f"/proc/{int(pid)}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except OSError:
        return False


# --- the three commands ---


def _sections(args) -> tuple[pathlib.Path, DeploySections]:
    """-> (the profile the services read, its deploy sections)."""
    profile = resolve(args.profile)
    return profile, load_deploy(read_profile(profile), args.run)


def visible_cards() -> int | None:
    """How many GPUs this host has (nvidia-smi -L), or None without nvidia-smi."""
    try:
        done = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=30)
    except (FileNotFoundError, subprocess.TimeoutExpired):
        return None
    return sum(line.startswith("GPU ") for line in done.stdout.splitlines()) if done.returncode == 0 else None


def check_devices(sections: DeploySections, cards: int | None = -1) -> str | None:
    """The profile's card placement against the cards this host has: a message when it cannot work."""
    import dataclasses as dc

    cfg = sections.deploy
    if cfg.mps and control_binary() is None:
        return "deploy.mps is on but nvidia-cuda-mps-control is not on PATH (the NVIDIA driver's tools)"
    wanted = {f"deploy.devices.{f.name}": getattr(cfg.devices, f.name) for f in dc.fields(cfg.devices)}
    wanted.update({f"actor_pool.devices[{i}]": d for i, d in enumerate(sections.actor_pool.devices)})
    wanted = {k: v for k, v in wanted.items() if v}
    if cfg.platform != "gpu":
        return f"{next(iter(wanted))} names a card but deploy.platform is cpu" if wanted else None
    cards = visible_cards() if cards == -1 else cards
    if cards is None:
        return "deploy.platform is gpu but nvidia-smi finds no GPU on this host"
    for where, value in wanted.items():
        for card in str(value).split(","):
            if not card.strip().isdigit() or int(card) >= cards:
                return f"{where} = {value!r}: this host has {cards} card(s), numbered 0..{cards - 1}"
    return None


def up(args) -> int:
    profile, sections = _sections(args)
    check = subprocess.run([sys.executable, "-m", "deploy.profile", str(profile)], cwd=ROOT, capture_output=True,
                           text=True)
    if check.returncode != 0:
        print(check.stderr.strip() or check.stdout.strip(), file=sys.stderr)
        return 2
    if sections.deploy.engine == "ray":
        from deploy import ray_league

        return ray_league.up(args, profile, sections)
    problem = check_devices(sections)
    if problem:
        print(f"profile error: {problem}", file=sys.stderr)
        return 2
    services = tuple(args.services.split(",")) if args.services else sections.deploy.services
    unknown = [s for s in services if s not in START_ORDER]
    if unknown:
        print(f"pounce: unknown service {unknown[0]!r}", file=sys.stderr)
        return 2
    directory = run_dir(sections)
    if args.detach:
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "logs").mkdir(exist_ok=True)
        cmd = [sys.executable, "-m", "deploy.supervisor", "up", "--profile", args.profile, "--run", sections.run.name]
        if args.services:
            cmd += ["--services", args.services]
        with open(directory / "logs" / "supervisor.log", "ab") as log:
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    start_new_session=True)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            state = _read_run_file(directory)
            if state and state.get("supervisor_pid") == proc.pid and state["state"] == "up":
                print(f"run {sections.run.name!r} up (supervisor pid {proc.pid}); logs in {directory / 'logs'}")
                if state.get("dashboard_url"):
                    print(f"dashboard (once it listens, ~10 s): {state['dashboard_url']}")
                return 0
            if proc.poll() is not None:
                print((directory / "logs" / "supervisor.log").read_text()[-2000:], file=sys.stderr)
                return proc.returncode or 1
            time.sleep(0.2)
        print("pounce: the supervisor did not come up in 60 s", file=sys.stderr)
        return 1
    return Supervisor(profile, sections, services).serve()


STATUS_DOWN = 1  # no such run, or its supervisor is not running
STATUS_DEGRADED = 3  # the supervisor runs, but a service is down or backing off before a restart


def status(args) -> int:
    _, sections = _sections(args)
    if sections.deploy.engine == "ray":
        from deploy import ray_league

        return ray_league.status(args, sections)
    state = _read_run_file(run_dir(sections))
    if state is None:
        print(f"pounce: no run {sections.run.name!r} under {run_dir(sections)}", file=sys.stderr)
        return 1
    up_now = _alive(state["supervisor_pid"])
    for s in state["services"].values():
        s["alive"] = bool(s["pid"]) and up_now and _alive(s["pid"])
        s["uptime_s"] = round(time.time() - s["started"], 1) if s["alive"] else None
    state["supervisor_alive"] = up_now
    state["healthy"] = up_now and all(s["alive"] and s["state"] == "running" for s in state["services"].values())
    state["counters"] = {}
    if up_now and not args.no_query:
        from services.common.config import load_sections
        from services.common.zenoh_session import ZenohFile

        state["counters"] = service_counters(state["run"], load_sections(ZenohFile, state["profile"]).zenoh,
                                             state["endpoints"]["league_db"])
    # The exit status is a health check: 0 only when the run is up and every service runs.
    code = 0 if state["healthy"] else (STATUS_DEGRADED if up_now else STATUS_DOWN)
    if args.json:
        print(json.dumps(state, indent=1))
        return code
    print(f"run {state['run']}: {'up' if up_now else 'not running'} (supervisor pid {state['supervisor_pid']}, "
          f"profile {state['profile']})")
    if state.get("dashboard_url") and up_now:
        print(f"dashboard: {state['dashboard_url']}")
    print(f"{'service':18s} {'state':9s} {'pid':>8s} {'restarts':>8s} {'uptime s':>9s}  counters")
    for name, s in state["services"].items():
        counters = state["counters"].get(name, "")
        print(f"{name:18s} {s['state'] if up_now else 'down':9s} {str(s['pid'] or '-'):>8s} {s['restarts']:>8d} "
              f"{str(s['uptime_s'] or '-'):>9s}  {counters}")
    return code


def service_counters(run: str, zenoh_cfg, hub: str) -> dict[str, str]:
    """A few live numbers per service from their status queryables (best effort, 2 s), asked
    through the hub with `zenoh_cfg`'s credentials."""
    try:
        from services.common import keys
        from services.common.plumbing import query_status
        from services.common.zenoh_session import open_hub_client

        session = open_hub_client(zenoh_cfg, hub)
    except Exception:
        return {}
    try:
        out = {}
        for s in query_status(session, keys.status_any(run), timeout_s=2.0):
            c = s.get("counters", {})
            if s["service"] == "learner":
                out[f"learner_{s['role']}"] = f"version {c.get('version')}, updates {c.get('updates')}"
            elif s["service"] == "actor":
                prev = out.get("actor_pool", "")
                out["actor_pool"] = (prev + "; " if prev else "") + f"rollouts {c.get('rollouts')}"
            elif s["service"] == "evaluator":
                out["evaluator"] = f"round {s.get('round')}, episodes {c.get('episodes', 0)}"
        return out
    finally:
        session.close()


def down(args) -> int:
    _, sections = _sections(args)
    if sections.deploy.engine == "ray":
        from deploy import ray_league

        return ray_league.down(args, sections)
    directory = run_dir(sections)
    state = _read_run_file(directory)
    if state is None:
        print(f"pounce: no run {sections.run.name!r} under {directory}", file=sys.stderr)
        return 1
    pid = state["supervisor_pid"]
    if _alive(pid):
        os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + args.timeout
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        if _alive(pid):
            print(f"pounce: supervisor {pid} did not stop in {args.timeout} s: SIGKILL", file=sys.stderr)
            os.kill(pid, signal.SIGKILL)
    state = _read_run_file(directory) or state
    left = [(n, s["pid"]) for n, s in state["services"].items() if s["pid"] and _alive(s["pid"])]
    for name, service_pid in left:
        print(f"pounce: {name} (pid {service_pid}) outlived the supervisor: SIGKILL", file=sys.stderr)
        os.kill(service_pid, signal.SIGKILL)
    if state.get("mps") and state.get("state") != "stopped":  # the supervisor died before it quit the daemon
        try:
            code = MpsDaemon(pathlib.Path(state["mps"]["root"])).stop()
        except (MpsError, OSError) as err:
            code = f"failed: {err}"
        if code is not None:
            print(f"pounce: quit the MPS daemon the supervisor left ({code})", file=sys.stderr)
    print(f"run {state['run']!r} down")
    return 0


def scale(args) -> int:
    """The actor pool's size on the Ray engine (the embedded one restarts with a new profile)."""
    profile, sections = _sections(args)
    if sections.deploy.engine != "ray":
        print("pounce: scale is the Ray engine's (deploy.engine = ray); on one machine, change "
              "actor_pool.workers and run deploy/down then deploy/up", file=sys.stderr)
        return 2
    from deploy import ray_league

    return ray_league.scale(args, profile, sections)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="deploy", description="start, watch and stop a pounce run")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, fn in (("up", up), ("status", status), ("down", down), ("scale", scale)):
        p = sub.add_parser(name)
        p.add_argument("--profile", default="local", help="local | gpu | multigpu | cluster | a TOML file")
        p.add_argument("--run", help="run id (default: the profile's [run] name)")
        p.set_defaults(handler=fn)
        if name == "up":
            p.add_argument("--detach", action="store_true", help="supervise in the background")
            p.add_argument("--services", help="comma-separated subset of the profile's services")
            p.add_argument("--attach", action="store_true", help="Ray engine: follow the league until Ctrl-C")
        if name in ("up", "scale"):
            p.add_argument("--timeout", type=float, default=600.0,
                           help="Ray engine: seconds to wait for the services' actors to start")
        if name == "scale":
            p.add_argument("--workers", type=int, required=True, help="the actor pool's new number of workers")
        if name == "status":
            p.add_argument("--json", action="store_true")
            p.add_argument("--no-query", action="store_true", help="only the run file, no Zenoh queries")
        if name == "down":
            p.add_argument("--timeout", type=float, default=120.0)
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except ConfigError as err:
        print(f"profile error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
