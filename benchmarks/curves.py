"""A fused-trainer run's curves as a markdown table (for benchmarks/RESULTS.md).

    python benchmarks/curves.py runs/x/metrics.jsonl [--rows 12]

Each row averages the logged rows since the previous one (every logged row is one rollout's
rates), so short noisy windows do not decide a row. Columns: locomotion failure rate, the
same-era prey win rate (falls excluded), both roles' planar speeds, the curriculum's level cap
and difficulty, the share of decided episodes that ended in the safe zone, and for vision runs
the prey estimator's visibility accuracy.
"""

from __future__ import annotations

import argparse
import json
import math


COLUMNS = (
    ("locomotion failure", "locomotion_failure_rate", "{:.3f}"),
    ("prey win", "prey_win_rate", "{:.2f}"),
    ("predator m/s", "planar_speed/predator", "{:.2f}"),
    ("prey m/s", "planar_speed/prey", "{:.2f}"),
    ("level", "curriculum/level", "{:.0f}"),
    ("difficulty", "curriculum/difficulty", "{:.2f}"),
    ("safe-zone share", "safe_zone_share", "{:.3f}"),
    ("visibility acc. (prey)", "prey/estimator/visibility_accuracy", "{:.2f}"),
)


def _mean(rows, key):
    vals = [r[key] for r in rows if key in r and r[key] is not None and not math.isnan(r[key])]
    return sum(vals) / len(vals) if vals else None


def table(rows: list[dict], count: int = 12) -> str:
    for r in rows:
        decided = sum(r.get(f"episodes/{k}", 0.0) for k in ("caught", "safe_zone", "timeout"))
        r["safe_zone_share"] = r.get("episodes/safe_zone", 0.0) / decided if decided else float("nan")
    cols = [c for c in COLUMNS if any(c[1] in r for r in rows)]
    step = max(1, math.ceil(len(rows) / count))
    t0 = rows[0]["time"]
    out = ["| iteration | env-steps | wall s | " + " | ".join(c[0] for c in cols) + " |",
           "|---:|---:|---:|" + "---:|" * len(cols)]
    for end in list(range(step, len(rows), step)) + [len(rows)]:
        window = rows[max(0, end - step):end]
        last = window[-1]
        cells = []
        for _, key, fmt in cols:
            v = last[key] if key.startswith("curriculum/") else _mean(window, key)
            cells.append("–" if v is None else fmt.format(v))
        out.append(f"| {last['iteration']} | {last['env_steps'] / 1e6:.1f}M | {last['time'] - t0:.0f} | "
                   + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("metrics")
    parser.add_argument("--rows", type=int, default=12)
    args = parser.parse_args(argv)
    with open(args.metrics) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    if not rows:
        raise SystemExit(f"{args.metrics}: no rows")
    print(table(rows, args.rows))


if __name__ == "__main__":
    main()
