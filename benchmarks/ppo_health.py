"""A service run's PPO health, per learner, in windows of updates (issue 26): the approx KL and
clip fraction against the proximal policy, the behaviour KL and capped share of the decoupled
objective, the action std, the role's speed and the prey win rate, each the window's median;
and, since a median hides a runaway's first updates, the window's largest approx KL, the share
of its updates that `ppo.target_kl` stopped early and the updates dropped for a NaN or inf;
the share of action means past the clip, and the learning rate (adaptive under
`ppo.learning_rate_schedule`).
Healthy on-policy-like PPO reads approx KL ~0.01 and clip fraction ~0.1-0.2.

    python3 benchmarks/ppo_health.py RUN_DIR [--window 60]
RUN_DIR holds learner_predator/ and learner_prey/ with their metrics.jsonl (a league state's run/).
Metrics a run lacks (older runs have no behaviour_kl) read as '-'."""
import argparse
import math
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from services.common.metrics_log import read_jsonl  # noqa: E402

PPO_KEYS = ('approx_kl', 'clip_fraction', 'behaviour_kl', 'behaviour_weight_capped', 'action_std')


def window_medians(rows: list[dict], role: str, dropped_before: int = 0) -> dict[str, float | None]:
    """The window's medians of PPO_KEYS, speed and prey win; its largest approx KL (NaN where
    any update's was not finite); the share stopped early; the updates dropped for a NaN or inf
    in it (`updates_rejected_non_finite` is a running count: minus `dropped_before`)."""
    def values(key: str) -> list[float]:
        return [r[key] for r in rows if isinstance(r.get(key), (int, float))]

    def median(key: str) -> float | None:
        found = values(key)
        return statistics.median(found) if found else None
    medians = {k: median(f'{role}/ppo/{k}') for k in PPO_KEYS}
    medians['speed'] = median(f'planar_speed/{role}')
    medians['prey_win'] = median('prey_win_rate')
    kls = values(f'{role}/ppo/approx_kl')
    medians['kl_max'] = (max(kls) if all(math.isfinite(k) for k in kls) else math.nan) if kls else None
    stopped = values(f'{role}/ppo/early_stopped')
    medians['early_stopped'] = statistics.mean(stopped) if stopped else None
    dropped = values('updates_rejected_non_finite')
    medians['non_finite'] = dropped[-1] - dropped_before if dropped else None
    # The share of action-mean components past the env's clip at +-1, where a mean moves the
    # ratio and nothing the robot does (ppo.bounds_loss_coef; benchmarks/action_bounds.py).
    medians['mean_past_1'] = median(f'{role}/ppo/mean_past_1')
    # The step size each update took on average (ppo.learning_rate_schedule: fixed or adaptive).
    medians['learning_rate'] = median(f'{role}/ppo/learning_rate')
    return medians


def cell(key: str, value: float | None) -> str:
    """One table cell: '-' where the run lacks the metric; a count, a rate in e-notation, else 3 decimals."""
    if value is None:
        return '-'
    if key == 'non_finite':
        return str(int(value))
    return f'{value:.2e}' if key == 'learning_rate' else f'{value:.3f}'


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('run_dir', type=Path)
    parser.add_argument('--window', type=int, default=60)
    args = parser.parse_args()
    if args.window < 1:
        parser.error('--window must be >= 1')
    columns = ('first update',) + PPO_KEYS + ('speed', 'prey_win', 'approx_kl max', 'early_stopped', 'non_finite',
                                 'mean past 1', 'learning rate')
    for role in ('predator', 'prey'):
        path = args.run_dir / f'learner_{role}' / 'metrics.jsonl'
        if not path.is_file():
            parser.error(f'no {path}')
        rows = read_jsonl(path)  # a torn last line (a live run's file) is skipped
        print(f'\n{role} ({len(rows)} updates)\n| ' + ' | '.join(columns) + ' |\n|' + '---:|' * len(columns))
        dropped = 0
        for start in range(0, len(rows), args.window):
            window = rows[start:start + args.window]
            medians = window_medians(window, role, dropped)
            dropped += medians['non_finite'] or 0
            cells = [str(window[0].get('update_step', start))]
            cells += [cell(k, v) for k, v in medians.items()]
            print('| ' + ' | '.join(cells) + ' |')


if __name__ == '__main__':
    main()
