"""A deploy profile's whole stack on this host's card: every service comes up, the learners'
versions climb, and, with `deploy.mps`, every GPU process is a client of the run's MPS daemon
(the actor workers with their SM cap), and the daemon quits on `down`.

    python3 benchmarks/deploy_gpu.py --profile gpu --seconds 60

It starts the supervisor detached, as `deploy/up --detach` does, but without `deploy/setup`'s
venv, because the GPU machine has no network. The profile is copied with its league database,
run folder and Zenoh port moved to a temp folder. The script waits until both learners have
published two new versions (compiles done), then measures for `--seconds`: learned env-steps/s, updates,
the actors' rollouts and the evaluator's rounds. It reads each service's environment from /proc
and the daemon's server list, runs `down`, and prints one JSON object.

With `--state DIR` the league database, run folder and service state live in DIR instead, and a
DIR that holds an earlier chunk is resumed (the learners from their checkpoints, league_db with
everything, the evaluator from its round): one chunk of a league run that is chained over device
calls (issue 26), `benchmarks/league_chunk.sh`.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from deploy.mps import MpsDaemon  # noqa: E402
from deploy.profile import dump_toml, read_profile, resolve  # noqa: E402
from pipeline import counters, totals  # noqa: E402
from services.common import keys  # noqa: E402
from services.common.config import apply_overrides, parse_set  # noqa: E402
from services.common.plumbing import query_status  # noqa: E402
from services.common.zenoh_session import ZenohConfig, open_session  # noqa: E402
from tests.league_db.conftest import free_port  # noqa: E402

MPS_KEYS = ("CUDA_MPS_PIPE_DIRECTORY", "CUDA_MPS_ACTIVE_THREAD_PERCENTAGE", "XLA_PYTHON_CLIENT_MEM_FRACTION")


def environ(pid: int) -> dict[str, str]:
    try:
        raw = pathlib.Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return {}
    pairs = (item.split(b"=", 1) for item in raw.split(b"\0") if b"=" in item)
    return {k.decode(): v.decode(errors="replace") for k, v in pairs if k.decode() in MPS_KEYS}


def children(pid: int) -> list[int]:
    out = []
    for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--profile", default="gpu")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--warmup-timeout", type=float, default=600.0)
    parser.add_argument("--end-by", type=float, metavar="EPOCH_S",
                        help="stop measuring (and warming up) by this wall-clock time, whatever --seconds says: "
                             "a device call's limit is hard, and the state must still come back")
    parser.add_argument("--state", help="keep (and resume) the run in this folder instead of a temp one")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one profile key, as `pounce up --set` does (repeatable)")
    args = parser.parse_args()

    if args.state:
        tmp = pathlib.Path(args.state).resolve()
        tmp.mkdir(parents=True, exist_ok=True)
    else:
        tmp = pathlib.Path(tempfile.mkdtemp(prefix="pounce-deploy-gpu-"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    mapping = apply_overrides(read_profile(resolve(args.profile)), parse_set(args.set))
    mapping.setdefault("deploy", {})["run_dir"] = str(tmp / "run")
    mapping.setdefault("league_db", {}).update(db_url=f"sqlite:///{tmp}/league.sqlite", blob_dir=str(tmp / "blobs"),
                                               endpoint=endpoint)
    mapping.setdefault("zenoh", {})["connect"] = [endpoint]
    # Rerun's wheel cannot travel to the GPU machine: everything but the dashboard runs there.
    services = mapping.setdefault("deploy", {}).get("services", [])
    mapping["deploy"]["services"] = [s for s in services if s != "dashboard"]
    for section, key, value in (("learner", "checkpoint_dir", "run/learner_{role}"),
                                ("learner", "metrics_path", "run/learner_{role}/metrics.jsonl"),
                                ("learner", "tensorboard_dir", "run/tensorboard/learner_{role}"),
                                ("actor_pool", "state_dir", "run/actor_pool"), ("evaluator", "state_dir", "run/evaluator"),
                                ("evaluator", "metrics_path", "run/evaluator/metrics.jsonl"),
                                ("evaluator", "tensorboard_dir", "run/tensorboard/evaluator"),
                                ("evaluator", "recordings_dir", "run/recordings")):
        mapping.setdefault(section, {})[key] = str(tmp / value)
    run = "deploy-gpu"
    # The run's name in the profile too, so that the state's own profile.toml reads its league:
    # `pounce league standings --config STATE/profile.toml`.
    mapping.setdefault("run", {})["name"] = run
    profile = tmp / "profile.toml"
    profile.write_text(dump_toml(mapping))
    supervisor = [sys.executable, "-m", "deploy.supervisor"]
    up = subprocess.run([*supervisor, "up", "--profile", str(profile), "--run", run, "--detach"], cwd=ROOT,
                        capture_output=True, text=True, timeout=180)
    print(up.stdout.strip(), up.stderr.strip()[-2000:], file=sys.stderr, flush=True)
    result = {"profile": args.profile, "up_rc": up.returncode}
    session = open_session(ZenohConfig(connect=(endpoint,)))
    try:
        if up.returncode != 0:
            raise SystemExit(f"deploy up failed: {up.returncode}")
        t_up, deadline = time.monotonic(), time.monotonic() + args.warmup_timeout
        if args.end_by is not None:
            deadline = min(deadline, time.monotonic() + args.end_by - time.time())
        start_versions = None
        while True:
            statuses = query_status(session, keys.status_any(run))
            versions = totals(statuses)[4]
            if len(versions) == 2 and start_versions is None:
                start_versions = dict(versions)  # a resumed run starts where it stopped
            if len(versions) == 2 and min(versions[r] - start_versions[r] for r in versions) >= 2:
                break
            if time.monotonic() > deadline:
                raise SystemExit(f"the learners did not publish twice in {time.monotonic() - t_up:.0f} s: {versions}")
            time.sleep(2.0)
        result["warmup_s"] = round(time.monotonic() - t_up, 1)
        first, t0 = statuses, time.monotonic()
        seconds = args.seconds if args.end_by is None else max(0.0, min(args.seconds, args.end_by - time.time()))
        result["seconds_asked"], result["seconds_measured"] = args.seconds, round(seconds, 1)
        time.sleep(seconds)
        last, dt = query_status(session, keys.status_any(run)), time.monotonic() - t0
        (l0, *_), (l1, _, _, lags, versions) = totals(first), totals(last)
        c0, c1 = counters(first), counters(last)
        window = {k: v - c0.get(k, 0) for k, v in c1.items()}
        result.update({
            "learned_env_steps_per_s": (l1 - l0) / 2 / dt,
            "updates_per_learner": (window.get("predator/updates", 0) + window.get("prey/updates", 0)) / 2,
            "actor_rollouts": window.get("actors/rollouts", 0),
            "evaluator_rounds": [s.get("round") for s in last if s["service"] == "evaluator"],
            "versions": versions, "median_policy_lags": lags, "window_s": round(dt, 1),
        })
        state = json.loads((tmp / "run" / "run.json").read_text())
        envs = {}
        for name, s in state["services"].items():
            if s["pid"]:
                envs[name] = environ(s["pid"])
                if name == "actor_pool":
                    envs.update({f"actor_worker_{i}": environ(c) for i, c in enumerate(children(s["pid"]))})
        result["service_env"] = envs
        result["restarts"] = {name: s["restarts"] for name, s in state["services"].items()}
        if state.get("mps"):
            result["mps_server_list"] = MpsDaemon(pathlib.Path(state["mps"]["root"])).server_list()
        try:  # under MPS the card lists the MPS server, not the services
            apps = subprocess.run(["nvidia-smi", "--query-compute-apps=pid,process_name,used_memory",
                                   "--format=csv,noheader"], capture_output=True, text=True, timeout=30)
            result["compute_apps"] = apps.stdout.strip().splitlines()
        except FileNotFoundError:
            result["compute_apps"] = None
    finally:
        session.close()
        down = subprocess.run([*supervisor, "down", "--profile", str(profile), "--run", run], cwd=ROOT,
                              capture_output=True, text=True, timeout=300)
        result["down_rc"] = down.returncode
        state = json.loads((tmp / "run" / "run.json").read_text()) if (tmp / "run" / "run.json").is_file() else {}
        if state.get("mps"):
            result["mps_running_after_down"] = MpsDaemon(pathlib.Path(state["mps"]["root"])).running()
            result["mps_pipe_after_down"] = sorted(os.listdir(state["mps"]["pipe_directory"]))
        log = tmp / "run" / "logs" / "supervisor.log"
        if log.is_file():
            result["supervisor_log_tail"] = log.read_text()[-1500:].splitlines()
        print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
