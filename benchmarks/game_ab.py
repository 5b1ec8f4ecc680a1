"""Short A/B runs of the fused trainer side by side on one card: which game settings keep the
predator and the prey balanced (issue 26).

    python3 benchmarks/game_ab.py --out /tmp/ab --budget-s 560 --num-envs 2048 --seeds 0 1 --mps \\
        --arm baseline \\
        --arm lambda_0.5 env.reward.predator.instinct_lambda_s_per_m=0.5 env.reward.prey.instinct_lambda_s_per_m=0.5 \\
        --pack $OUT/ab.tar.gz

`--arm NAME [SECTION.KEY=VALUE ...]` (repeatable) is one setting: the base profile with those
`--set` overrides. Every arm runs once per seed, all at the same time, each in its own process
with an equal share of the card's memory (with --mps under the run's own CUDA MPS daemon, so
their kernels share the SMs instead of time-slicing). `--common KEY=VALUE` applies to every arm.

Training stops (SIGINT: each trainer writes its last checkpoint pair) when the budget less the
evaluation reserve has passed. Then every run's pair at the largest iteration that *all* runs
reached (checkpoints are `--checkpoint-every` apart) plays `--episodes` whole episodes from fresh
resets (`checkpoint_outcomes.py`), so the arms compare at equal iterations and env-steps.
`--catch-incentive-envs N` then reads each pair's critic with `catch_incentive.py` (N lanes, one
episode each): the predator's value just outside the capture radius against what a catch pays,
in the summary as `catch_incentive` per run (after the episodes, so budget the reserve for both).

Writes OUT/summary.json (per run and pooled per arm: outcome counts, rates with 95% Wilson
intervals, mean speeds, the trainer's metrics at the common iteration) and OUT/<arm>_s<seed>/
{metrics.jsonl, outcomes.json, train.log, outcomes.log}; `--pack FILE` tars all of it but the
checkpoints (what a device call can bring back).

`--resume` continues the runs OUT already holds (each from its newest checkpoint pair; the same
arms, seeds, profile and --num-envs, or it refuses), so a run can grow over several calls, with
`--max-iterations` keeping the arms level. benchmarks/ab_state.sh carries that state between
machines.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import signal
import subprocess
import sys
import tarfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.checkpoint_outcomes import outcome_rates  # noqa: E402

NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def parse_arms(raw: list[list[str]]) -> dict[str, list[str]]:
    arms: dict[str, list[str]] = {}
    for name, *overrides in raw:
        if not NAME.match(name):
            raise SystemExit(f"--arm {name!r}: names are letters, digits, '.', '_' and '-'")
        if name in arms:
            raise SystemExit(f"--arm {name!r} is named twice")
        for kv in overrides:
            if "=" not in kv:
                raise SystemExit(f"--arm {name}: {kv!r} is not SECTION.KEY=VALUE")
        arms[name] = overrides
    if not arms:
        raise SystemExit("name at least one --arm")
    return arms


def iterations_of(run_dir: pathlib.Path) -> set[int]:
    """Iterations with a complete checkpoint pair (the prey file is written last)."""
    return {int(p.name.split("-")[1].split(".")[0]) for p in (run_dir / "checkpoints").glob("iter-*.prey.ckpt")}


def metrics_at(run_dir: pathlib.Path, iteration: int) -> dict | None:
    path = run_dir / "metrics.jsonl"
    if not path.is_file():
        return None
    row = None
    for line in path.read_text().splitlines():
        m = json.loads(line)
        if m.get("iteration") == iteration:
            row = m
    return row


def last_metrics(run_dir: pathlib.Path) -> dict | None:
    path = run_dir / "metrics.jsonl"
    lines = path.read_text().splitlines() if path.is_file() else []
    return json.loads(lines[-1]) if lines else None


def resume_point(run_dir: pathlib.Path, command: dict, resume: bool) -> int:
    """The iteration a run continues from (0: it starts fresh). Refuses to mix settings: a run
    folder that holds checkpoints is continued only under --resume and with the same arm, seed,
    overrides, profile and --num-envs as the call that wrote it."""
    reached = iterations_of(run_dir)
    if not reached:
        return 0
    if not resume:
        raise SystemExit(f"{run_dir} already holds checkpoints (up to iteration {max(reached)}): pass --resume "
                         "to continue it, or choose another --out")
    path = run_dir / "command.json"
    previous = json.loads(path.read_text()) if path.is_file() else {}
    changed = [k for k in command if previous.get(k) != command[k]]
    if changed:
        raise SystemExit(f"--resume: {run_dir} was trained with other settings ({', '.join(changed)}: "
                         f"{[previous.get(k) for k in changed]} then, {[command[k] for k in changed]} now)")
    return max(reached)


NEAR_M = (0.55, 1.0)
"""Just outside the capture radius: where a predator that prices a catch below its chase hovers."""


def near_capture(report: dict) -> dict:
    """catch_incentive.py's one pair -> the predator's steps-weighted V and catch pay over NEAR_M, and
    the share of its steps there."""
    rows = report["predator"]["by_distance"]
    total = sum(r["steps"] for r in rows)
    near = [r for r in rows if r["steps"] and NEAR_M[0] <= r["distance_m"][0] and r["distance_m"][1] <= NEAR_M[1]]
    n = sum(r["steps"] for r in near)
    value = sum(r["value"] * r["steps"] for r in near) / n if n else None
    pay = sum(r["catch_pay"] * r["steps"] for r in near) / n if n else None
    return {"near_share": n / total if total else 0.0, "value": value, "catch_pay": pay,
            "value_per_catch": value / pay if n and pay else None,
            "caught": report["caught"], "episodes_ended": report["episodes_ended"]}


def wait_or_kill(proc: subprocess.Popen, deadline: float) -> bool:
    """Waits for `proc` until `deadline` (time.monotonic()); past it, kills its process group.
    -> whether it ended on its own."""
    try:
        proc.wait(timeout=max(1.0, deadline - time.monotonic()))
        return True
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        return False


def run_catch_incentive(out: pathlib.Path, names: list[str], iteration: int, num_envs: int, steps: int,
                        env: dict, deadline: float) -> dict[str, dict]:
    """benchmarks/catch_incentive.py on each run's pair at `iteration`, side by side, killed at the
    deadline -> {run: near_capture(...)} for those that finished."""
    procs = {}
    for name in names:
        ckpt = out / name / "checkpoints"
        cmd = [sys.executable, "benchmarks/catch_incentive.py", "--pair", str(ckpt / f"iter-{iteration:08d}.predator.ckpt"),
               str(ckpt / f"iter-{iteration:08d}.prey.ckpt"), "--num-envs", str(num_envs), "--steps", str(steps),
               "--json", str(out / name / "catch_incentive.json")]
        log = open(out / name / "catch_incentive.log", "w")
        procs[name] = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                       start_new_session=True)
    found = {}
    for name, p in procs.items():
        if not wait_or_kill(p, deadline):
            print(f"{name}: catch_incentive.py did not finish before the budget's end", flush=True)
        path = out / name / "catch_incentive.json"
        if p.returncode == 0 and path.is_file():
            (pair,) = json.loads(path.read_text())["pairs"]
            found[name] = near_capture(pair)
    return found


def stop_all(procs: dict[str, subprocess.Popen], grace_s: float) -> None:
    for p in procs.values():
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)  # the trainer checkpoints, then exits
    deadline = time.monotonic() + grace_s
    for p in procs.values():
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def pack(out: pathlib.Path, target: str) -> None:
    """OUT without checkpoints (and the MPS folders) as a tar.gz at `target`, written atomically."""
    tmp = f"{target}.tmp"
    with tarfile.open(tmp, "w:gz") as tar:
        tar.add(out, arcname=out.name, filter=lambda t: None if "/checkpoints" in t.name or "/mps" in t.name else t)
    os.replace(tmp, target)


def mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def pooled(results: list[dict]) -> dict:
    """Outcome counts of several runs (seeds) of one arm, summed, with their rates."""
    counts: dict[str, int] = {}
    for r in results:
        for k, v in r["counts"].items():
            counts[k] = counts.get(k, 0) + v
    episodes = sum(counts.values())
    steps = sum(r["episodes"] * r["mean_length_steps"] for r in results)
    speeds = {role: sum(r["planar_speed_mps"][role] * r["episodes"] * r["mean_length_steps"] for r in results)
              / max(steps, 1.0) for role in ("predator", "prey")}
    return {"runs": len(results), "episodes": episodes, "counts": counts,
            **outcome_rates(counts), "planar_speed_mps": speeds,
            "prey_win_per_seed": [r["prey_win"]["rate"] for r in results],
            "locomotion_failure_per_seed": [r["locomotion_failure"]["rate"] for r in results]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="folder for the runs and summary.json")
    parser.add_argument("--config", default="deploy/recipes/fused_gpu.toml", help="the base profile")
    parser.add_argument("--arm", nargs="+", action="append", required=True, metavar="NAME [KEY=VALUE ...]")
    parser.add_argument("--common", nargs="*", default=[], metavar="KEY=VALUE", help="overrides of every arm")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--num-envs", type=int, default=2048)
    parser.add_argument("--budget-s", type=float, default=560.0, help="the whole script's wall-clock budget")
    parser.add_argument("--eval-reserve-s", type=float, default=130.0, help="of the budget, kept for the episodes")
    parser.add_argument("--checkpoint-every", type=int, default=10)
    parser.add_argument("--max-iterations", type=int, default=100000,
                        help="stop each run here (e.g. another call's common iteration, for equal iterations)")
    parser.add_argument("--episodes", type=int, default=1024, help="whole episodes per run (one per lane)")
    parser.add_argument("--catch-incentive-envs", type=int, default=0,
                        help="after the episodes, this many lanes of benchmarks/catch_incentive.py on each run's "
                             "pair (the predator's value of going on against what a catch pays it); 0: off")
    parser.add_argument("--catch-incentive-steps", type=int, default=1000, help="policy steps of each such lane")
    parser.add_argument("--mps", action="store_true", help="run the processes under a CUDA MPS daemon of their own")
    parser.add_argument("--memory", type=float, default=0.9, help="the share of the card's memory all runs split")
    parser.add_argument("--resume", action="store_true",
                        help="continue the runs OUT already holds from their newest checkpoint pair (same arms, "
                             "seeds, profile and --num-envs); runs it lacks start fresh")
    parser.add_argument("--pack", help="write a tar.gz of OUT without checkpoints here (also every 90 s of "
                                        "training, so a call cut short still brings the curves back)")
    args = parser.parse_args(argv)
    start = time.monotonic()
    arms = parse_arms(args.arm)
    for kv in args.common:
        if "=" not in kv:
            parser.error(f"--common {kv!r} is not SECTION.KEY=VALUE")
    if args.catch_incentive_envs < 0 or args.catch_incentive_steps < 1:
        parser.error("--catch-incentive-envs must be >= 0 and --catch-incentive-steps >= 1")
    if args.budget_s <= args.eval_reserve_s + 60:
        parser.error("--budget-s must leave at least 60 s of training beyond --eval-reserve-s")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = {f"{arm}_s{seed}": (arm, seed) for arm in arms for seed in args.seeds}
    commands = {name: {"arm": arm, "seed": seed, "overrides": [*args.common, *arms[arm]], "config": args.config,
                       "num_envs": args.num_envs} for name, (arm, seed) in runs.items()}
    resumed = {name: resume_point(out / name, commands[name], args.resume) for name in runs}
    for name, iteration in resumed.items():
        if iteration:
            print(f"{name}: resuming at iteration {iteration}", flush=True)

    env = dict(os.environ, PYTHONUNBUFFERED="1", XLA_PYTHON_CLIENT_MEM_FRACTION=f"{args.memory / len(runs):.3f}")
    daemon = None
    if args.mps:
        from deploy.mps import MpsDaemon

        daemon = MpsDaemon(out / "mps")
        daemon.start()
        env = daemon.client_env(env)
    procs: dict[str, subprocess.Popen] = {}
    try:
        for name, (arm, seed) in runs.items():
            run_dir = out / name
            run_dir.mkdir(exist_ok=True)
            sets = [x for kv in [*args.common, *arms[arm]] for x in ("--set", kv)]
            cmd = [sys.executable, "-m", "services.cli", "train-fused", "--config", args.config,
                   "--run-dir", str(run_dir), "--seed", str(seed), "--num-envs", str(args.num_envs),
                   "--checkpoint-every", str(args.checkpoint_every), "--iterations", str(args.max_iterations),
                   "--no-progress", *(["--resume"] if resumed[name] else []), *sets]
            (run_dir / "command.json").write_text(json.dumps({**commands[name], "argv": cmd}, indent=1))
            log = open(run_dir / "train.log", "a" if resumed[name] else "w")
            procs[name] = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                           start_new_session=True)
        train_until = start + args.budget_s - args.eval_reserve_s
        next_report = time.monotonic() + 30
        next_pack = time.monotonic() + 90
        while time.monotonic() < train_until and any(p.poll() is None for p in procs.values()):
            time.sleep(1.0)
            if time.monotonic() >= next_report:
                next_report += 30
                row = {n: (last_metrics(out / n) or {}).get("iteration") for n in runs}
                print(f"[{time.monotonic() - start:4.0f} s] iterations: {row}", flush=True)
            if args.pack and time.monotonic() >= next_pack:
                next_pack += 90
                pack(out, args.pack)
        stop_all(procs, grace_s=40.0)
        train_s = time.monotonic() - start
        exits = {n: p.returncode for n, p in procs.items()}
        reached = {n: iterations_of(out / n) for n in runs}
        common = set.intersection(*[r for r in reached.values() if r]) if any(reached.values()) else set()
        iteration = max(common) if common else None
        print(f"training stopped at {train_s:.0f} s; exits {exits}; common iteration {iteration}", flush=True)

        outcomes: dict[str, dict] = {}
        incentives: dict[str, dict] = {}
        if iteration is not None:
            eval_procs = {}
            for name in runs:
                if iteration not in reached[name]:
                    continue
                cmd = [sys.executable, "benchmarks/checkpoint_outcomes.py", str(out / name), "--num-envs",
                       str(args.episodes), "--iteration", str(iteration), "--json", str(out / name / "outcomes.json")]
                log = open(out / name / "outcomes.log", "w")
                eval_procs[name] = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                                    start_new_session=True)
            deadline = start + args.budget_s - 10
            for name, p in eval_procs.items():
                if not wait_or_kill(p, deadline):  # said here, since its log stops mid-compile
                    print(f"{name}: checkpoint_outcomes.py did not finish before the budget's end "
                          f"(more --eval-reserve-s on a cold card)", flush=True)
                path = out / name / "outcomes.json"
                if p.returncode == 0 and path.is_file():
                    outcomes[name] = json.loads(path.read_text())
            if args.catch_incentive_envs:
                incentives = run_catch_incentive(out, list(outcomes), iteration, args.catch_incentive_envs,
                                                 args.catch_incentive_steps, env, deadline)
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
        if daemon is not None:
            daemon.stop()

    summary = {"args": vars(args), "train_s": train_s, "common_iteration": iteration, "runs": {}, "arms": {}}
    for name, (arm, seed) in runs.items():
        summary["runs"][name] = {
            "arm": arm, "seed": seed, "overrides": [*args.common, *arms[arm]], "exit": exits[name],
            "last_iteration": max(reached[name]) if reached[name] else 0,
            "metrics_at_common": None if iteration is None else metrics_at(out / name, iteration),  # with env_steps
            "outcomes": outcomes.get(name),
            "catch_incentive": incentives.get(name),
        }
    for arm in arms:
        done = [outcomes[f"{arm}_s{s}"] for s in args.seeds if f"{arm}_s{s}" in outcomes]
        summary["arms"][arm] = pooled(done) if done else None
        if done:  # the policies' std at the common iteration: a role whose std climbs is not learning (RESULTS.md)
            rows = [summary["runs"][f"{arm}_s{s}"]["metrics_at_common"] or {} for s in args.seeds]
            summary["arms"][arm]["action_std"] = {
                role: mean([r[f"{role}/ppo/action_std"] for r in rows if f"{role}/ppo/action_std" in r])
                for role in ("predator", "prey")}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    print(f"{'arm':24s} {'runs':>4s} {'episodes':>8s} {'fail':>6s} {'prey win':>9s} {'95% CI':>13s} {'v_pred':>6s} "
          f"{'v_prey':>6s} {'std_pred':>8s} {'std_prey':>8s}")
    for arm, s in summary["arms"].items():
        if s is None:
            print(f"{arm:24s} (no outcomes)")
            continue
        pw = s["prey_win"]
        print(f"{arm:24s} {s['runs']:4d} {s['episodes']:8d} {s['locomotion_failure']['rate']:6.3f} {pw['rate']:9.3f} "
              f"{pw['ci95'][0]:6.3f}-{pw['ci95'][1]:5.3f} {s['planar_speed_mps']['predator']:6.2f} "
              f"{s['planar_speed_mps']['prey']:6.2f} {fmt(s['action_std']['predator']):>8s} {fmt(s['action_std']['prey']):>8s}"
              f"  per seed {['%.2f' % x for x in s['prey_win_per_seed']]}")
    for name, near in incentives.items():
        print(f"{name}: within {NEAR_M[0]}-{NEAR_M[1]} m of the prey {near['near_share']:.3f} of the predator's steps, "
              f"its V there {fmt(near['value'])} against a catch's {fmt(near['catch_pay'])} "
              f"(V / catch {fmt(near['value_per_catch'])}); {near['caught']} caught in {near['episodes_ended']} episodes")
    if args.pack:
        pack(out, args.pack)
        print(f"packed {args.pack}: {os.path.getsize(args.pack)} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
