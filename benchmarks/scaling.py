"""Scaling of the service pipeline over the cards of one host (issue 11).

    python3 benchmarks/scaling.py --cards 1 2 4 8 --workers-per-card 2 --num-envs 4096 --seconds 60

For each card count N (only those this host has; the rest are listed as skipped) it runs the
whole pipeline of benchmarks/pipeline.py -- league_db, both learners, the actor pool -- laid
out by deploy/placement.py on cards 0 .. N-1, and reports learned env-steps/s, the Zenoh
traffic per second, the median policy lag, and the scaling efficiency: rate(N) / (N x rate(1)).
All rows come from one run on one machine.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import pipeline as pipeline_bench  # noqa: E402

from deploy.placement import spread  # noqa: E402
from deploy.supervisor import visible_cards  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cards", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--workers-per-card", type=int, default=2)
    parser.add_argument("--num-envs", type=int, default=4096, help="envs per actor worker")
    parser.add_argument("--horizon", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--inbox", type=int, default=8)
    parser.add_argument("--pace", type=int, default=2,
                        help="actor_pool.max_rollouts_per_version: 2 lets the actors roll out during an update")
    parser.add_argument("--trajectories-per-update", type=int, default=0,
                        help="learner.trajectories_per_update; 0: one per worker (the batch grows with the cards)")
    parser.add_argument("--warmup-timeout", type=float, default=900.0)
    parser.add_argument("--host-cards", type=int, help="override what nvidia-smi finds (e.g. 1 on a CPU host)")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    have = args.host_cards if args.host_cards is not None else (visible_cards() or 0)
    rows, skipped = [], [n for n in args.cards if n > have]
    print(f"host cards: {have}; skipped (not on this host): {skipped or '-'}", flush=True)
    print(f"{'cards':>5} {'workers':>7} {'learned env-steps/s':>20} {'MB/s on Zenoh':>14} {'lag':>4} {'efficiency':>10}",
          flush=True)
    for n in [n for n in args.cards if n <= have]:
        placement = spread(n, args.workers_per_card)
        tmp = pathlib.Path(tempfile.mkdtemp(prefix=f"pounce-scaling-{n}-"))
        run_args = argparse.Namespace(**{**vars(args), "workers": placement.workers,
                                         "trajectories_per_update": args.trajectories_per_update or placement.workers})
        row = {"cards": n, "workers": placement.workers, **pipeline_bench.pipeline(run_args, tmp, placement)}
        base = rows[0]["learned_env_steps_per_s"] if rows and rows[0]["cards"] == 1 else None
        row["efficiency"] = row["learned_env_steps_per_s"] / (n * base) if base else (1.0 if n == 1 else None)
        rows.append(row)
        eff = f"{row['efficiency']:10.2f}" if row["efficiency"] is not None else f"{'-':>10}"
        print(f"{n:5d} {placement.workers:7d} {row['learned_env_steps_per_s']:20.4g} "
              f"{row['wire_bytes_per_s'] / 1e6:14.1f} {row['median_policy_lag']!s:>4} {eff}", flush=True)
    result = {"host_cards": have, "skipped": skipped, "rows": rows, "args": vars(args)}
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
