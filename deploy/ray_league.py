"""The league on a Ray cluster (`[deploy] engine = "ray"`): every service is a detached Ray
actor in the run's namespace, named `<run>.<service>` (`<run>.actor_worker_<i>` for the pool).

    deploy/up --profile cluster [--attach]      # start what is missing; returns (or follows)
    deploy/status --profile cluster             # each actor: node, state, restarts; live counters
    deploy/scale --profile cluster --workers 4  # the actor pool grows or shrinks, nothing else restarts
    deploy/down --profile cluster

Each actor runs its service's own process (`pounce service ...`), as our supervisor does on one
machine, for three reasons: the services stay free of any engine (the same process runs under
the supervisor, by hand or here, and no service imports deploy code); a service's environment
(JAX platform, memory fraction, the cards Ray gives the actor) is set before JAX starts; and a
service keeps its clean SIGTERM stop (Zenoh entities undeclared, files finished). The actor
watches its process; when the process exits unasked, the actor's own process exits, which Ray
counts as an actor failure and restarts (`max_restarts=-1`), on another node when the node is
gone. No restart loop of ours runs on this path. The service process gets POUNCE_PARENT_PID, so
it stops when its actor dies.

The hub: league_db's actor asks for the custom resource only the node with its database volume
declares (`ray.db_resource`), so Ray places it there. Its router listens on mutual TLS at
`tls/<its node's address>:<ray.hub_port>`, never on plaintext. Every other actor asks
league_db's actor for that endpoint in its constructor, again after every restart, so no address
is written in the profile.

Credentials: each node already has its credentials folder, for Ray's own TLS (its daemons run
with RAY_TLS_CA_CERT pointing into it; on Kubernetes it is the mounted Secret). The actors take
the Zenoh member pair from that same folder and write each service a node-local profile with
the hub endpoint and those paths, so no private key travels through Ray's object store. The
hub's access control admits only that certificate's common name under pounce/**.

Storage: league_db's database lives on its node. The learners' checkpoints, the evaluator's
state and the services' logs live under paths every node mounts (the run folder), as Ray Train
asks of multi-node checkpoints: a learner restarted on another node resumes from its last
checkpoint there.

Ray serializes actor arguments and replies itself (cloudpickle, over its token-authenticated
mutual-TLS channel). Only strings, numbers and maps cross it here.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from typing import Any

from deploy import cluster as door
from deploy.profile import ROOT, START_ORDER, DeploySections, dump_toml, load_deploy, run_dir
from deploy.supervisor import service_command, service_env

WORKER = "actor_worker_"


def actor_names(sections: DeploySections, workers: int | None = None) -> list[str]:
    """The run's actors in start order: the hub, the learners, the evaluator, then one per worker."""
    services = sorted(sections.deploy.services, key=START_ORDER.__getitem__)
    names = [s for s in services if s != "actor_pool"]
    if "actor_pool" in services:
        count = sections.actor_pool.workers if workers is None else workers
        names += [f"{WORKER}{i}" for i in range(count)]
    return names


def kind_of(name: str) -> str:
    """A service's kind, what its per-kind settings are keyed by: a worker is `actor_pool`."""
    return "actor_pool" if name.startswith(WORKER) else name


def _command(name: str, profile: pathlib.Path, run: str) -> list[str]:
    if name.startswith(WORKER):
        return [sys.executable, "-m", "services.cli", "service", "actor-worker", "--config", str(profile),
                "--run", run, "--index", name[len(WORKER):]]
    return service_command(name, profile, run)


def node_credentials() -> pathlib.Path:
    """This node's credentials folder: where its Ray daemons' TLS CA lives."""
    ca = os.environ.get("RAY_TLS_CA_CERT")
    if not ca:
        raise RuntimeError("this Ray node runs without TLS (RAY_TLS_CA_CERT unset): start it with "
                           "python -m deploy.cluster head|join")
    folder = pathlib.Path(ca).parent
    missing = [n for n in (f"{door.ZENOH_CERTIFICATE}.pem", f"{door.ZENOH_CERTIFICATE}.key")
               if not (folder / n).is_file()]
    if missing:
        raise RuntimeError(f"{folder} lacks the Zenoh member pair {missing} (python -m deploy.cluster credentials)")
    return folder


def service_profile(mapping: dict, hub: str, credentials: pathlib.Path) -> dict:
    """The profile one service reads on its node: the user's, with the bus set by the cluster
    (a TLS client of the hub; the hub's router admits only the member certificate)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in mapping.items()}
    out["zenoh"] = {"mode": "client", "connect": [hub], "tls_root_ca": str(credentials / "ca.pem"),
                    "tls_certificate": str(credentials / f"{door.ZENOH_CERTIFICATE}.pem"),
                    "tls_private_key": str(credentials / f"{door.ZENOH_CERTIFICATE}.key"),
                    "acl_common_names": [door.ZENOH_CERTIFICATE]}
    out["league_db"] = {**out.get("league_db", {}), "endpoint": hub}
    out.pop("ray", None)
    return out


def _listening(endpoint: str) -> bool:
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    try:
        with socket.create_connection((host, int(port)), timeout=0.5):
            return True
    except OSError:
        return False


class ServiceHost:
    """One service's process on whichever node Ray put this actor (see the module's doc)."""

    def __init__(self, name: str, profile_text: str, run: str):
        import ray

        self.name, self.run = name, run
        mapping = tomllib.loads(profile_text)
        self.sections = load_deploy(mapping, run)
        self.cfg = self.sections.deploy
        self.node = ray.util.get_node_ip_address()
        credentials = node_credentials()
        if name == "league_db":
            self.hub = f"tls/{self.node}:{self.sections.ray.hub_port}"
        else:
            hub = ray.get_actor(f"{run}.league_db", namespace=self.sections.ray.namespace)
            self.hub = ray.get(hub.endpoint.remote(), timeout=300)
        self.private = pathlib.Path(tempfile.mkdtemp(prefix=f"pounce-{run}-{name}-"))  # 0700
        profile = self.private / "profile.toml"
        profile.write_text(dump_toml(service_profile(mapping, self.hub, credentials)))
        logs = run_dir(self.sections) / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        self.log = logs / f"{name}.log"
        self.stopping = False
        with open(self.log, "ab") as log:
            log.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {name} on Ray node {self.node} "
                      f"(actor pid {os.getpid()})\n".encode())
            log.flush()
            self.proc = subprocess.Popen(_command(name, profile, run), cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, env=service_env(self.cfg, kind_of(name), os.environ))
        self.started = time.time()
        self.reconstructed = ray.get_runtime_context().was_current_actor_reconstructed
        threading.Thread(target=self._watch, daemon=True, name="watch-service").start()

    def _watch(self):
        code = self.proc.wait()
        if self.stopping:
            return
        lived = time.time() - self.started
        with open(self.log, "ab") as log:
            log.write(f"=== {self.name} exited with {code} after {lived:.1f} s: its actor exits, Ray restarts it\n"
                      .encode())
        if lived < self.cfg.stable_after_s:
            time.sleep(self.cfg.backoff_max_s)  # a service that dies young does not spin its node
        shutil.rmtree(self.private, ignore_errors=True)
        os._exit(1)

    def endpoint(self, timeout_s: float = 240.0) -> str:
        """The hub's router endpoint, once it accepts connections (league_db's actor)."""
        deadline = time.monotonic() + timeout_s
        while not _listening(self.hub):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"league_db is not listening on {self.hub}; see {self.log}")
            time.sleep(0.2)
        return self.hub

    def status(self) -> dict[str, Any]:
        alive = self.proc.poll() is None
        return {"name": self.name, "node": self.node, "actor_pid": os.getpid(), "pid": self.proc.pid,
                "state": "stopping" if self.stopping else ("running" if alive else "exited"),
                "uptime_s": round(time.time() - self.started, 1), "hub": self.hub, "log": str(self.log),
                "reconstructed": self.reconstructed}

    def stop(self) -> int | None:
        """SIGTERM to the service, SIGKILL after deploy.stop_timeout_s; -> its exit code."""
        self.stopping = True
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=self.cfg.stop_timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        shutil.rmtree(self.private, ignore_errors=True)
        return self.proc.returncode


# --- the driver: deploy/up, status, scale, down on the cluster ---


def _out(*args, **kwargs):
    """What the deploy command prints for its user: on the process's own stdout, which Ray's
    messages (sent to sys.stdout once connected) never reach, so `status --json` stays JSON."""
    print(*args, **kwargs, file=sys.__stdout__, flush=True)


def connect(sections: DeploySections):
    """A Ray driver on the cluster at ray.address with the credentials (token and mutual TLS).
    From here on sys.stdout is stderr: Ray prints its own warnings there."""
    sys.stdout = sys.stderr
    env = door.node_env(pathlib.Path(sections.ray.credentials) if pathlib.Path(sections.ray.credentials).is_absolute()
                        else ROOT / sections.ray.credentials)
    os.environ.update(env)  # before Ray starts its clients: they read these
    import ray

    if not ray.is_initialized():
        ray.init(address=sections.ray.address, namespace=sections.ray.namespace, log_to_driver=False,
                 runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
    return ray


def _actor_class(ray):
    return ray.remote(ServiceHost)


def _options(sections: DeploySections, name: str) -> dict[str, Any]:
    kind = kind_of(name)
    ray_cfg = sections.ray
    options: dict[str, Any] = {
        "name": f"{sections.run.name}.{name}", "namespace": ray_cfg.namespace, "lifetime": "detached",
        "get_if_exists": True, "max_restarts": -1, "max_task_retries": 0, "max_concurrency": 4,
        "num_cpus": ray_cfg.num_cpus.of(kind), "num_gpus": ray_cfg.num_gpus.of(kind)}
    if name == "league_db":
        options["resources"] = {ray_cfg.db_resource: 1}  # pinned to the database volume's node
    else:
        options["scheduling_strategy"] = "SPREAD"  # workers and learners over the nodes
    return options


def _existing(ray, sections: DeploySections) -> dict[str, Any]:
    """The run's live actors by service name."""
    prefix = f"{sections.run.name}."
    out = {}
    for entry in ray.util.list_named_actors(all_namespaces=True):
        if entry["namespace"] == sections.ray.namespace and entry["name"].startswith(prefix):
            with contextlib.suppress(ValueError):
                out[entry["name"][len(prefix):]] = ray.get_actor(entry["name"], namespace=sections.ray.namespace)
    return out


def _say(sections: DeploySections, text: str):
    _out(f"{time.strftime('%H:%M:%S')} pounce[{sections.run.name}] {text}")


def _start(ray, sections: DeploySections, profile: pathlib.Path, names: list[str], timeout_s: float) -> int:
    cls = _actor_class(ray)
    text = profile.read_text()
    existing = _existing(ray, sections)
    handles = {}
    try:
        for name in names:
            if name in existing:
                continue
            handles[name] = cls.options(**_options(sections, name)).remote(name, text, sections.run.name)
            if name == "league_db":  # the hub first: every other actor asks it for its endpoint
                hub = ray.get(handles[name].endpoint.remote(), timeout=timeout_s)
                _say(sections, f"league_db serving on {hub}")
        states = dict(zip(handles, ray.get([h.status.remote() for h in handles.values()], timeout=timeout_s)))
    except (ray.exceptions.RayError, TimeoutError) as err:
        print(f"pounce: a service did not start on the cluster (deploy/status shows which; deploy/down "
              f"removes what did): {err}", file=sys.stderr)
        return 1
    for name, s in states.items():
        _say(sections, f"{name} started on {s['node']} (pid {s['pid']}); log {s['log']}")
    return 0


def up(args, profile: pathlib.Path, sections: DeploySections) -> int:
    ray = connect(sections)
    names = actor_names(sections)
    workers = [n for n in _existing(ray, sections) if n.startswith(WORKER)]
    if workers:  # a running pool keeps its size (deploy/scale changes it)
        names = [n for n in names if not n.startswith(WORKER)]
    code = _start(ray, sections, profile, names, timeout_s=args.timeout)
    if code:
        return code
    _say(sections, f"up on the Ray cluster at {sections.ray.address} (namespace {sections.ray.namespace}); "
         f"deploy/status and deploy/down --profile {args.profile}")
    if getattr(args, "attach", False):
        _follow(ray, sections)
    return 0


def _follow(ray, sections: DeploySections):
    """Status lines every `status_every_s` until Ctrl-C. The signal only sets a flag: a
    KeyboardInterrupt raised inside a `ray.get` can be swallowed by Ray's signal check (the
    follower then never detached, in CI under load), where a flag is read on the next turn."""
    detach = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: detach.set())
    _say(sections, "attached: Ctrl-C detaches, the league keeps running")
    try:
        while not detach.wait(sections.deploy.status_every_s):
            line = "  ".join(f"{s['name']}:{s['state']}@{s['node']}" for s in _statuses(ray, sections))
            if not detach.is_set():
                _say(sections, line)
    finally:
        signal.signal(signal.SIGINT, previous)
    _say(sections, "detached")


def _statuses(ray, sections: DeploySections) -> list[dict[str, Any]]:
    existing = _existing(ray, sections)
    restarts = _restart_counts(ray)
    names = sorted(existing, key=lambda n: (START_ORDER.get(kind_of(n), 99), n))
    # Asked all at once: one 10 s wait for the lot, not 10 s for each actor that does not answer.
    refs = {name: existing[name].status.remote() for name in names}
    answered = set(ray.wait(list(refs.values()), num_returns=len(refs), timeout=10)[0]) if refs else set()
    out = []
    for name in names:
        handle = existing[name]
        try:
            if refs[name] not in answered:
                raise TimeoutError
            s = ray.get(refs[name], timeout=1)
        except (ray.exceptions.RayError, TimeoutError) as err:
            s = {"name": name, "node": "-", "pid": None, "state": "restarting", "error": type(err).__name__}
        s["restarts"] = restarts.get(handle._actor_id.hex())
        out.append(s)
    return out


def _restart_counts(ray) -> dict[str, int]:
    """Each actor's restarts from the GCS's actor table. That table is reached through
    `ray._private.state`: Ray's public state API goes through the dashboard, which listens on
    the head's loopback only. Empty when it is not there."""
    try:
        from ray._private import state

        return {actor_id: int(row.get("NumRestarts", 0)) for actor_id, row in state.actors().items()}
    except Exception:  # noqa: BLE001 - a private table; status still works without it
        return {}


def status(args, sections: DeploySections) -> int:
    import json

    from deploy.supervisor import STATUS_DEGRADED, STATUS_DOWN, service_counters

    ray = connect(sections)
    rows = _statuses(ray, sections)
    expected = [n for n in actor_names(sections) if not n.startswith(WORKER)]
    seen = {s["name"] for s in rows}
    missing = [n for n in expected if n not in seen]
    healthy = bool(rows) and not missing and all(s["state"] == "running" for s in rows)
    hub = next((s["hub"] for s in rows if s.get("hub")), None)
    counters = {}
    if hub and not args.no_query:
        counters = service_counters(sections.run.name, _driver_zenoh(sections, hub), hub)
    code = 0 if healthy else (STATUS_DEGRADED if rows else STATUS_DOWN)
    if args.json:
        _out(json.dumps({"run": sections.run.name, "engine": "ray", "address": sections.ray.address,
                          "healthy": healthy, "missing": missing, "services": rows, "counters": counters}, indent=1))
        return code
    _out(f"run {sections.run.name}: {'up' if rows else 'not running'} on the Ray cluster at {sections.ray.address}"
          + (f"; missing {', '.join(missing)}" if missing and rows else ""))
    _out(f"{'service':18s} {'state':10s} {'node':15s} {'pid':>8s} {'restarts':>8s} {'uptime s':>9s}  counters")
    for s in rows:
        name = s["name"]
        shown = counters.get("actor_pool" if name.startswith(WORKER) else name, "")
        _out(f"{name:18s} {s['state']:10s} {s['node']:15s} {str(s.get('pid') or '-'):>8s} "
              f"{str(s.get('restarts', '?')):>8s} {str(s.get('uptime_s', '-')):>9s}  {shown}")
    return code


def _driver_zenoh(sections: DeploySections, hub: str):
    """A TLS client of the hub with the credentials folder's member pair."""
    from services.common.config import ZenohConfig

    creds = pathlib.Path(sections.ray.credentials)
    creds = creds if creds.is_absolute() else ROOT / creds
    return ZenohConfig(mode="client", connect=(hub,), tls_root_ca=str(creds / "ca.pem"),
                       tls_certificate=str(creds / f"{door.ZENOH_CERTIFICATE}.pem"),
                       tls_private_key=str(creds / f"{door.ZENOH_CERTIFICATE}.key"))


def _stop(ray, sections: DeploySections, names_handles: list[tuple[str, Any]]):
    """Stops each service (SIGTERM through its actor), then ends the actor for good."""
    timeout = sections.deploy.stop_timeout_s + 15
    pending = {name: handle.stop.remote() for name, handle in names_handles}
    for name, ref in pending.items():
        try:
            code = ray.get(ref, timeout=timeout)
            _say(sections, f"{name} stopped ({code})")
        except (ray.exceptions.RayError, TimeoutError) as err:
            _say(sections, f"{name} did not stop cleanly ({type(err).__name__}): killing its actor")
    for _, handle in names_handles:
        ray.kill(handle, no_restart=True)


def scale(args, profile: pathlib.Path, sections: DeploySections) -> int:
    if args.workers < 0:
        print("pounce: --workers must be >= 0", file=sys.stderr)
        return 2
    ray = connect(sections)
    existing = _existing(ray, sections)
    if "league_db" not in existing:
        print(f"pounce: run {sections.run.name!r} is not up on the cluster (deploy/up first)", file=sys.stderr)
        return 1
    workers = sorted((n for n in existing if n.startswith(WORKER)), key=lambda n: int(n[len(WORKER):]))
    extra = [(n, existing[n]) for n in workers if int(n[len(WORKER):]) >= args.workers]
    if extra:
        _stop(ray, sections, extra)
    wanted = [f"{WORKER}{i}" for i in range(args.workers) if f"{WORKER}{i}" not in existing]
    code = _start(ray, sections, profile, wanted, timeout_s=args.timeout) if wanted else 0
    _say(sections, f"actor pool: {len(workers)} -> {args.workers} workers")
    return code


def down(args, sections: DeploySections) -> int:
    ray = connect(sections)
    existing = _existing(ray, sections)
    if not existing:
        print(f"pounce: no run {sections.run.name!r} on the cluster at {sections.ray.address}", file=sys.stderr)
        return 1
    order = sorted(existing, key=lambda n: (START_ORDER.get(kind_of(n), 99), n), reverse=True)  # the hub last
    _stop(ray, sections, [(n, existing[n]) for n in order if n != "league_db"])
    if "league_db" in existing:
        _stop(ray, sections, [("league_db", existing["league_db"])])
    _out(f"run {sections.run.name!r} down")
    return 0
