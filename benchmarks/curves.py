"""A run's curves as a markdown table (for benchmarks/RESULTS.md): a fused trainer's or a
service run's.

    python benchmarks/curves.py runs/x/metrics.jsonl [--rows 12]    # a fused run (or its folder)
    python benchmarks/curves.py runs/gpu                             # a service run's folder

A service run's rows are its predator learner's (the rollouts it learned from, its PPO
metrics), each joined with the prey learner's `prey/...` metrics and the evaluator's Nash value
nearest in time. Where the learners logged them, three more prey-win columns keep the opponents
apart: the same-era games (both learners' live params), the predator's games against league
preys, and the prey's against league predators (`prey/vs_league/...`, from the prey learner).

Each row pools the logged rows since the previous one. The two rates are over the pooled
episodes (falls over all ended episodes; the prey win rate over the decided ones, falls
excluded), so a logged row that holds a burst of lanes timing out together weighs by its
episodes, not as one rate among many; the other columns average the rows. Columns: those two
rates, both roles' planar speeds, the curriculum's level cap and difficulty, the share of
decided episodes that ended in the safe zone, for vision runs the prey estimator's
visibility accuracy, and both policies' mean action std (the actions are clipped to [-1, 1]).
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from services.common.metrics_log import read_jsonl  # noqa: E402
from sim.outcome import DECIDED, FALLS, PREY_WINS  # noqa: E402

COLUMNS = (
    ("locomotion failure", "locomotion_failure_rate", "{:.3f}"),
    ("prey win", "prey_win_rate", "{:.2f}"),
    ("prey win, same-era games", "vs_same_era/prey_win_rate", "{:.2f}"),
    ("prey win, predator vs league", "vs_league/prey_win_rate", "{:.2f}"),
    ("prey win, prey vs league", "prey/vs_league/prey_win_rate", "{:.2f}"),
    ("predator m/s", "planar_speed/predator", "{:.2f}"),
    ("prey m/s", "planar_speed/prey", "{:.2f}"),
    ("level", "curriculum/level", "{:.0f}"),
    ("difficulty", "curriculum/difficulty", "{:.2f}"),
    ("safe-zone share", "safe_zone_share", "{:.3f}"),
    ("visibility acc. (prey)", "prey/estimator/visibility_accuracy", "{:.2f}"),
    ("action std (predator)", "predator/ppo/action_std", "{:.2f}"),
    ("action std (prey)", "prey/ppo/action_std", "{:.2f}"),
    ("policy lag", "policy_lag/median", "{:.1f}"),
    ("Nash value", "nash_value", "{:.2f}"),
)


def _nearest(rows: list[dict], t: float) -> dict | None:
    return min(rows, key=lambda r: abs(r.get("time", 0.0) - t)) if rows else None


def load_run(path: str | pathlib.Path) -> list[dict]:
    """A metrics file, a fused run's folder or a service run's folder -> rows to tabulate."""
    path = pathlib.Path(path)
    if path.is_file():
        return _one_file(read_jsonl(path))
    if (path / "metrics.jsonl").is_file():
        return _one_file(read_jsonl(path / "metrics.jsonl"))
    learners = {role: path / f"learner_{role}" / "metrics.jsonl" for role in ("predator", "prey")}
    if not learners["predator"].is_file():
        raise SystemExit(f"{path}: neither metrics.jsonl nor learner_predator/metrics.jsonl")
    rows = read_jsonl(learners["predator"])
    prey = read_jsonl(learners["prey"]) if learners["prey"].is_file() else []
    evaluator = path / "evaluator" / "metrics.jsonl"
    rounds = read_jsonl(evaluator) if evaluator.is_file() else []
    for r in rows:
        other = _nearest(prey, r.get("time", 0.0))
        if other is not None:
            r.update({k: v for k, v in other.items() if k.startswith("prey/")})
            r.update({f"prey/{k}": v for k, v in other.items() if k.startswith("vs_league/")})
        latest = _nearest(rounds, r.get("time", 0.0))
        if latest is not None and "nash_value" in latest:
            r["nash_value"] = latest["nash_value"]
    return rows


def _one_file(rows: list[dict]) -> list[dict]:
    """A lone prey learner's file: its games against league predators go in the prey's column
    (`vs_league/` in a learner's own file is its own role's league games)."""
    prey_only = any("prey/ppo/action_std" in r for r in rows) and not any("predator/ppo/action_std" in r for r in rows)
    if prey_only:
        rows = [{(f"prey/{k}" if k.startswith("vs_league/") else k): v for k, v in r.items()} for r in rows]
    return rows


def _count(rows, outcomes, prefix=""):
    return sum(r.get(f"{prefix}episodes/{o.name.lower()}", 0.0) for r in rows for o in outcomes)


POOLED = ("locomotion_failure_rate", "prey_win_rate")


def _pooled(rows, key):
    """A headline rate over the episodes of all `rows` (None where they hold none); a service
    learner's `vs_<group>/` rate over that opponent group's episodes."""
    head, _, rate = key.rpartition("/")
    prefix = f"{head}/" if head else ""
    if rate == "locomotion_failure_rate":
        num, den = _count(rows, FALLS, prefix), _count(rows, FALLS + DECIDED, prefix)
    else:
        num, den = _count(rows, PREY_WINS, prefix), _count(rows, DECIDED, prefix)
    return num / den if den else None


def _mean(rows, key):
    vals = [r[key] for r in rows if key in r and r[key] is not None and not math.isnan(r[key])]
    return sum(vals) / len(vals) if vals else None


def trainer_seconds(rows: list[dict]) -> list[float]:
    """Seconds the trainer ran up to each row, from each row's window (its env-steps since the
    row before over its env-steps/s). Unlike the rows' clock times this leaves out the gaps
    between chained chunks of one run (other processes, other machines); a chunk's compile
    counts, in its first window."""
    total, prev, out = 0.0, 0, []
    for r in rows:
        rate = r.get("env_steps_per_s") or 0.0
        if rate > 0:
            total += max(r["env_steps"] - prev, 0) / rate
        prev = r["env_steps"]
        out.append(total)
    return out


def table(rows: list[dict], count: int = 12) -> str:
    seconds = trainer_seconds(rows)
    for r in rows:
        decided = _count([r], DECIDED)
        r["safe_zone_share"] = r.get("episodes/safe_zone", 0.0) / decided if decided else float("nan")
    cols = [c for c in COLUMNS if any(c[1] in r for r in rows)]
    step = max(1, math.ceil(len(rows) / count))
    out = ["| iteration | env-steps | trainer s | " + " | ".join(c[0] for c in cols) + " |",
           "|---:|---:|---:|" + "---:|" * len(cols)]
    for end in list(range(step, len(rows), step)) + [len(rows)]:
        window = rows[max(0, end - step):end]
        last = window[-1]
        cells = []
        for _, key, fmt in cols:
            if key.startswith("curriculum/"):
                v = last[key]
            elif key.rpartition("/")[2] in POOLED:
                v = _pooled(window, key)
            else:
                v = _mean(window, key)
            cells.append("–" if v is None else fmt.format(v))
        out.append(f"| {last['iteration']} | {last['env_steps'] / 1e6:.1f}M | {seconds[end - 1]:.0f} | "
                   + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("metrics", help="a metrics.jsonl, or a fused or service run's folder")
    parser.add_argument("--rows", type=int, default=12)
    args = parser.parse_args(argv)
    rows = load_run(args.metrics)
    if not rows:
        raise SystemExit(f"{args.metrics}: no rows")
    print(table(rows, args.rows))


if __name__ == "__main__":
    main()
