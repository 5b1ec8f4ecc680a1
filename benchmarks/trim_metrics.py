"""Keeps the headline columns of a fused trainer's or a service learner's metrics.jsonl (for
committing under runs/).

    python benchmarks/trim_metrics.py runs/x/metrics.jsonl benchmarks/runs/x.jsonl
"""

import json
import sys

KEEP = (
    "iteration", "env_steps", "env_steps_per_s", "time", "episodes", "locomotion_failure_rate",
    "prey_win_rate", "planar_speed/predator", "planar_speed/prey", "distance_m",
    "episodes/caught", "episodes/safe_zone", "episodes/timeout", "episodes/pred_fell", "episodes/prey_fell",
    "predator/loss/value", "prey/loss/value", "predator/ppo/approx_kl", "prey/ppo/approx_kl",
    "predator/ppo/action_std", "prey/ppo/action_std", "predator/ppo/clip_fraction", "prey/ppo/clip_fraction",
    "predator/ppo/behaviour_kl", "prey/ppo/behaviour_kl",
    # the guards' and the action bounds' (issue 26): early stops, dropped updates, means past the clip
    *(f"{role}/{key}" for role in ("predator", "prey") for key in (
        "ppo/early_stopped", "ppo/steps_taken", "ppo/rejected_non_finite", "ppo/ratio_mean", "ppo/mean_past_1",
        "loss/bounds", "ppo/learning_rate")),
    "updates_rejected_non_finite",
    "curriculum/level", "curriculum/difficulty", "terrain/level_mean",
    "predator/estimator/loss", "prey/estimator/loss",
    "predator/estimator/visibility_accuracy", "prey/estimator/visibility_accuracy",
    "predator/estimator/position_mse", "prey/estimator/position_mse",
    # a service learner's: its param version, policy lag and rollouts pooled per line
    "update_step", "version", "policy_lag/median", "policy_lag/max", "rollouts", "dropped_stale",
)
# ... and its per-opponent columns, whole (outcome counts, rates, speeds, rollouts: a dozen each)
KEEP_PREFIXES = ("vs_same_era/", "vs_league/")


def main(src, dst):
    with open(src) as f, open(dst, "w") as out:
        for line in f:
            row = json.loads(line)
            kept = {k: row[k] for k in KEEP if k in row}
            kept.update({k: v for k, v in row.items() if k.startswith(KEEP_PREFIXES)})
            out.write(json.dumps(kept) + "\n")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(f"usage: {sys.argv[0]} SRC_METRICS_JSONL DST_JSONL")
    main(*sys.argv[1:3])
