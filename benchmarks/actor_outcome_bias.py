"""What the actor pool's training outcomes say about a checkpoint pair, against whole episodes
(issue 26: why the learners' logged prey win is not the whole-episode one).

    python3 benchmarks/actor_outcome_bias.py --predator P.ckpt --prey Q.ckpt --num-envs 256 \\
        --assignments 2 --json bias.json

An actor worker resets its envs whenever its opponent changes (services/actor_pool/service.py),
and then plays one assignment: `assignment_rollouts` rollouts of `horizon` steps (the gpu
profile's 32 x 32 = 1024 steps, about one episode). It counts the episodes that end inside the
assignment (sim.rollout.rollout_stats), and those counts are what the learners log as prey win
and failure. Under `env.random_episode_start` each reset starts the first episode at a random
step, so most episodes counted in an assignment are cut short by the timeout, and the episode
that follows is counted only if it ends before the next reset. This script plays the pair the
way an actor does, once with the random start and once with whole first episodes, and counts
each way as the learners do. Sampled actions, as in training.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.checkpoint_outcomes import outcome_rates  # noqa: E402
from benchmarks.cross_play import load_pair, pair_paths  # noqa: E402


def play_assignments(env, networks, params, assignments: int, rollouts: int, horizon: int, random_start: bool,
                     seed: int) -> dict:
    """`assignments` actor assignments from a reset each -> the outcome counts the learners log
    (episodes that ended inside an assignment), the rates and each role's mean planar speed."""
    import jax
    import numpy as np

    from sim.outcome import COLUMNS as names
    from sim.rollout import make_rollout, rollout_stats
    from sim.scene import ROLES

    rollout = jax.jit(make_rollout(env, networks, horizon))
    stats_of = jax.jit(rollout_stats)
    counts = dict.fromkeys(names, 0)
    speeds = np.zeros(len(ROLES))
    key = jax.random.PRNGKey(seed)
    start = time.perf_counter()
    for a in range(assignments):
        key, k_reset = jax.random.split(key)
        state = env.reset(k_reset, random_start=random_start)
        for _ in range(rollouts):
            key, k = jax.random.split(key)
            state, traj = rollout(params, state, k)
            stats = jax.device_get(stats_of(traj))
            for name in names:
                counts[name] += int(stats[f"episodes/{name}"])
            speeds += [float(stats[f"planar_speed/{role}"]) for role in ROLES]
        print(f"random start {random_start}: assignment {a + 1}/{assignments}: {time.perf_counter() - start:.0f} s",
              file=sys.stderr, flush=True)
    return {
        "random_start": random_start, "episodes": sum(counts.values()), "counts": counts, **outcome_rates(counts),
        "planar_speed_mps": {role: float(speeds[i] / (assignments * rollouts)) for i, role in enumerate(ROLES)},
        "seconds": time.perf_counter() - start,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--predator", required=True, help="the predator's checkpoint file (or league blob)")
    parser.add_argument("--prey", required=True, help="the prey's checkpoint file (or league blob)")
    parser.add_argument("--config", help="take [env] from this profile instead of the predator's checkpoint")
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--assignments", type=int, default=2, help="assignments per arm, each from a reset")
    parser.add_argument("--assignment-rollouts", type=int, default=32, help="the profile's actor_pool value")
    parser.add_argument("--horizon", type=int, default=32, help="the profile's actor_pool value")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    if min(args.num_envs, args.assignments, args.assignment_rollouts, args.horizon) < 1:
        parser.error("--num-envs, --assignments, --assignment-rollouts and --horizon must be at least 1")
    paths = pair_paths(parser, args)

    env, networks, params, _, _ = load_pair(paths, args.config, args.num_envs)
    steps = args.assignment_rollouts * args.horizon
    if steps < env.config.episode_steps:
        print(f"note: an assignment ({steps} steps) is shorter than an episode ({env.config.episode_steps})",
              file=sys.stderr)
    arms = [play_assignments(env, networks, params, args.assignments, args.assignment_rollouts, args.horizon,
                             random_start, args.seed) for random_start in (True, False)]
    result = {"predator": str(paths["predator"]), "prey": str(paths["prey"]), "game": env.config.sim_version,
              "num_envs": args.num_envs, "assignments": args.assignments, "assignment_steps": steps, "arms": arms}
    for arm in arms:
        pw, lf = arm["prey_win"], arm["locomotion_failure"]
        print(f"random start {arm['random_start']}: {arm['episodes']} episodes counted "
              f"({', '.join(f'{k} {v}' for k, v in arm['counts'].items())}); prey win {pw['rate']:.3f} "
              f"(95% {pw['ci95'][0]:.3f}-{pw['ci95'][1]:.3f}), failure {lf['rate']:.3f}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
