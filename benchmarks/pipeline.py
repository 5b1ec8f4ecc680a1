"""The service pipeline vs the fused loop on one device: learned env-steps/s, bytes, policy lag.

    python3 benchmarks/pipeline.py --workers 2 --num-envs 4096 --seconds 120

Starts league_db, both learners and the actor pool as separate processes sharing the device
through XLA memory fractions, waits until both learners publish their second version (compiles
done), then measures for `--seconds`: learned agent-steps/s per learner (from their status
queryables), bytes per agent-step sent by the actors, and the learners' median policy lag. Then
runs the fused trainer with the same total number of envs for the same time in this process.

`--mps` runs the services under CUDA's Multi-Process Service, so that the card runs their kernels
side by side instead of time-slicing their contexts; the fused baseline runs after the daemon has
quit, as a plain process. `--mps-actor-threads 100 70` runs the pipeline once per cap on the
actor workers' share of the card's SMs (`--repeats` times each), all against one fused baseline.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time
import unittest.mock

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.actor_pool.pace import pace_problem  # noqa: E402
from services.common import keys  # noqa: E402
from services.common.plumbing import query_status  # noqa: E402
from services.common.zenoh_session import ZenohConfig, open_session  # noqa: E402
from tests.league_db.conftest import free_port  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
import fused_iteration  # noqa: E402


def profile(tmp, endpoint, workers, num_envs, horizon, inbox=8, pace=0, placement=None, trajectories_per_update=1):
    text = f"""
[run]
name = "bench"
[zenoh]
connect = ["{endpoint}"]
[league_db]
db_url = "sqlite:///{tmp}/league.sqlite"
blob_dir = "{tmp}/blobs"
endpoint = "{endpoint}"
[learner]
checkpoint_dir = "{tmp}/learner_{{role}}"
checkpoint_every = 50
inbox = {inbox}
trajectories_per_update = {trajectories_per_update}
data_parallel = {"true" if placement is not None and placement.data_parallel else "false"}
[actor_pool]
workers = {workers}
num_envs = {num_envs}
horizon = {horizon}
matchmaking = false
max_rollouts_per_version = {pace}
state_dir = "{tmp}/actor_pool"
"""
    if placement is not None:
        text += "devices = [" + ", ".join(f'"{d}"' for d in placement.actor_devices) + "]\n"
    path = tmp / "profile.toml"
    path.write_text(text)
    return path


def totals(statuses):
    learned = sum(s["counters"]["agent_steps"] for s in statuses if s["service"] == "learner")
    sent = sum(s["counters"]["bytes_sent"] for s in statuses if s["service"] == "actor")
    produced = sum(s["counters"]["agent_steps"] for s in statuses if s["service"] == "actor")
    lags = [s["median_policy_lag"] for s in statuses if s["service"] == "learner" and s["median_policy_lag"] is not None]
    versions = {s["role"]: s["counters"].get("version", 0) for s in statuses if s["service"] == "learner"}
    return learned, sent, produced, lags, versions


def counters(statuses):
    """The counters that explain a rate: per learner role its updates, trajectories and stale
    drops and time spent waiting for a batch; summed over the actor workers their rollouts, time
    spent waiting for params and time spent waiting for their sender thread."""
    out = {}
    for s in statuses:
        c = s["counters"]
        if s["service"] == "learner":
            for name in ("updates", "trajectories", "dropped_stale", "wait_s"):
                out[f"{s['role']}/{name}"] = c.get(name, 0)
        elif s["service"] == "actor":
            for name in ("rollouts", "pace_wait_s", "pace_timeouts", "send_wait_s"):
                out[f"actors/{name}"] = out.get(f"actors/{name}", 0) + c.get(name, 0)
    return out


def pipeline(args, tmp, placement=None, actor_threads=None):
    """The services on this host's cards: all on the default one, or as `placement`
    (deploy/placement.py) puts them -> learned env-steps/s, bytes, lag. `actor_threads` caps
    the actor workers' share of the card's SMs under MPS (percent; None: no cap)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    workers = placement.workers if placement is not None else args.workers
    path = profile(tmp, endpoint, workers, args.num_envs, args.horizon, args.inbox, args.pace, placement,
                   args.trajectories_per_update)
    procs = []

    def start(fraction, *cmd, cards=None, threads=None):
        env = dict(os.environ, XLA_PYTHON_CLIENT_MEM_FRACTION=str(fraction))
        if cards is not None:
            env["CUDA_VISIBLE_DEVICES"] = cards
        if threads is not None:  # read by each MPS client when its CUDA context starts
            env["CUDA_MPS_ACTIVE_THREAD_PERCENTAGE"] = str(threads)
        log = open(tmp / f"{cmd[0]}-{len(procs)}.log", "wb")
        procs.append(subprocess.Popen([sys.executable, "-m", "services.cli", "service", *cmd, "--config", str(path)],
                                      cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT))

    start(0.01, "league-db", cards="0" if placement is not None else None)
    time.sleep(1.0)
    if placement is None:
        start(args.learner_fraction, "learner", "--role", "predator")
        start(args.learner_fraction, "learner", "--role", "prey")
        # The pool's workers inherit the fraction: the pool process itself imports no JAX.
        start((1.0 - 2 * args.learner_fraction - 0.05) / args.workers, "actor-pool", threads=actor_threads)
    else:  # the pool sets each worker's CUDA_VISIBLE_DEVICES from actor_pool.devices
        start(placement.learner_fraction, "learner", "--role", "predator", cards=placement.learner_predator)
        start(placement.learner_fraction, "learner", "--role", "prey", cards=placement.learner_prey)
        start(placement.worker_fraction, "actor-pool", threads=actor_threads)
    session = open_session(ZenohConfig(connect=(endpoint,)))
    try:
        deadline = time.monotonic() + args.warmup_timeout
        def statuses():
            return query_status(session, keys.status_any("bench"))

        while True:
            _, _, _, _, versions = totals(statuses())
            if len(versions) == 2 and min(versions.values()) >= 3:
                break
            if time.monotonic() > deadline:
                raise TimeoutError(f"pipeline did not warm up: {versions}")
            time.sleep(1.0)
        first = statuses()
        t0 = time.monotonic()
        time.sleep(args.seconds)
        last = statuses()
        dt = time.monotonic() - t0
        (l0, s0, p0, _, _), c0 = totals(first), counters(first)
        (l1, s1, p1, lags, _), c1 = totals(last), counters(last)
    finally:
        session.close()
        for p in procs[::-1]:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
    return {
        # one env-step = both robots; each learner learns one agent-step per env-step
        "learned_env_steps_per_s": (l1 - l0) / 2 / dt,
        "bytes_per_agent_step": (s1 - s0) / max(1, p1 - p0),
        "median_policy_lag": sorted(lags)[len(lags) // 2] if lags else None,
        "wire_bytes_per_s": (s1 - s0) / dt,
        "window_counters": {k: round(v - c0.get(k, 0), 3) for k, v in sorted(c1.items())},
    }


@contextlib.contextmanager
def mps_daemon(tmp):
    """CUDA MPS for the services started inside (deploy/mps.py: private folders, told to quit on
    the way out, leaving the card as it was found)."""
    from deploy.mps import MpsDaemon, MpsError

    daemon = MpsDaemon(tmp / "mps")
    try:
        daemon.start()
    except MpsError as err:
        raise SystemExit(f"--mps: {err}") from None
    with unittest.mock.patch.dict(os.environ, daemon.env()):  # the services inherit the folders
        try:
            yield
        finally:
            print(f"mps daemon quit: rc {daemon.stop()}", file=sys.stderr)


def fused(args, tmp):
    from services.common.config import load_toml
    from services.learner import fused as fused_lib

    cfg = load_toml(fused_lib.FusedConfig, None, {
        "train.num_envs": args.num_envs * args.workers, "train.horizon": args.horizon, "train.iterations": 10**6,
        "train.run_dir": str(tmp / "fused"), "train.checkpoint_every": 10**6,
    })
    import jax

    trainer, (learners, opt, state), _ = fused_iteration.compiled(cfg)
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < args.seconds:
        learners, opt, state, m = trainer.iteration_fn(learners, opt, state, jax.random.PRNGKey(100 + n))
        n += 1
    jax.block_until_ready(m)
    return {"learned_env_steps_per_s": n * trainer.env_steps_per_iteration / (time.monotonic() - t0)}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--num-envs", type=int, default=16, help="envs per actor worker")
    parser.add_argument("--horizon", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--learner-fraction", type=float, default=0.15)
    parser.add_argument("--inbox", type=int, default=8, help="learner inbox (trajectories); BLOCK when full")
    parser.add_argument("--pace", type=int, default=1,
                        help="actor_pool.max_rollouts_per_version (0: actors never wait for new params)")
    parser.add_argument("--trajectories-per-update", type=int, default=None,
                        help="learner.trajectories_per_update (default: --workers, so that one update learns "
                             "from as many envs as one fused iteration)")
    parser.add_argument("--warmup-timeout", type=float, default=900.0)
    parser.add_argument("--mps", action="store_true",
                        help="run the services under CUDA MPS (the fused baseline runs without it)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="pipeline runs (each with fresh services) against one fused baseline; "
                             "'pipeline' and 'ratio' are the median run's (the lower middle one for an even count)")
    parser.add_argument("--mps-actor-threads", type=int, nargs="+", default=None, metavar="PERCENT",
                        help="with --mps: cap the actor workers' share of the card's SMs "
                             "(CUDA_MPS_ACTIVE_THREAD_PERCENTAGE), one set of --repeats runs per value, "
                             "all against one fused baseline; 100 is no cap")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    if args.mps_actor_threads is not None:
        if not args.mps:
            parser.error("--mps-actor-threads needs --mps (the cap is an MPS client setting)")
        if any(not 1 <= t <= 100 for t in args.mps_actor_threads):
            parser.error(f"--mps-actor-threads takes percentages in 1..100, got {args.mps_actor_threads}")
        if len(set(args.mps_actor_threads)) != len(args.mps_actor_threads):
            parser.error(f"--mps-actor-threads names a cap twice: {args.mps_actor_threads} (use --repeats)")
    if args.trajectories_per_update is None:
        args.trajectories_per_update = args.workers
    problem = pace_problem(args.pace, args.workers, args.trajectories_per_update, matchmaking=False)
    if problem:  # the profile's names, as `deploy/up` would say it
        parser.error(problem)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="pounce-pipeline-"))
    caps = args.mps_actor_threads or [None]
    runs = {cap: [] for cap in caps}
    with mps_daemon(tmp) if args.mps else contextlib.nullcontext():
        for cap in caps:
            for i in range(args.repeats):
                run_dir = tmp / f"run-{cap}-{i}"  # fresh learners each time: no resumed checkpoints
                run_dir.mkdir()
                runs[cap].append(pipeline(args, run_dir, actor_threads=cap))
                print(f"pipeline run {i + 1}/{args.repeats}" + (f" (actors at {cap}% of SMs)" if cap else "")
                      + f": {runs[cap][-1]['learned_env_steps_per_s']:.4g} learned env-steps/s",
                      file=sys.stderr, flush=True)
                if args.json:  # what a call cut off before the fused baseline still brings back
                    pathlib.Path(args.json).write_text(json.dumps(
                        {"runs": {str(c): r for c, r in runs.items()}, "args": vars(args)}, indent=1))
    baseline = fused(args, tmp)
    rate = baseline["learned_env_steps_per_s"]

    def summary(r):
        # the lower middle run for an even count: a median that never flatters
        median = sorted(r, key=lambda x: x["learned_env_steps_per_s"])[(len(r) - 1) // 2]
        return {"pipeline": median, "ratio": median["learned_env_steps_per_s"] / rate,
                "ratios": [x["learned_env_steps_per_s"] / rate for x in r]}

    by_cap = {cap: summary(r) for cap, r in runs.items()}
    # 'pipeline' and 'ratio' are the first cap's (no cap without --mps-actor-threads)
    first = by_cap[caps[0]]
    result = {"pipeline": first["pipeline"], "fused": baseline, "args": vars(args), "ratio": first["ratio"]}
    if args.repeats > 1:
        result["runs"] = runs[caps[0]]
        result["ratios"] = first["ratios"]
    if len(caps) > 1:
        result["by_actor_threads"] = {str(cap): s for cap, s in by_cap.items()}
    print(json.dumps(result, indent=1))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
