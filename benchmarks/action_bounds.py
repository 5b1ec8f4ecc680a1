"""Where each policy's action means sit against the env's action clip [-1, 1] (issue 26).

    python3 benchmarks/action_bounds.py --pair PREDATOR.ckpt PREY.ckpt [--pair ...] \\
        [--num-envs 64] [--steps 256] [--json out.json]

Each pair plays `--steps` sampled policy steps from fresh resets (the same seed for every pair),
and each role's action mean is read on the inputs it met. The env clips every action to [-1, 1],
so a mean past the clip moves nothing the robot does, while the log-probs PPO's ratio is made of
still move with it: a policy whose means drift outward makes ever larger ratios for the same
change in behaviour. The league's prey ran away at update 820 with a ratio of 7e18 at a fixed
std of 1.2 (RESULTS.md, twentieth session); this shows whether its means had drifted past the
clip, and whether the predator's had. Checkpoints are any file the project writes for one role
(learner `step-*.ckpt`, fused `iter-*.<role>.ckpt`, league blobs), as in cross_play.py.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.cross_play import add_pair_arguments, check_pair_arguments, pairs_game, role_params  # noqa: E402

THRESHOLDS = (1.0, 2.0, 3.0, 5.0)


def mean_stats(mean) -> dict:
    """|mean| over every step, lane and action dimension -> quantiles and shares past each bound."""
    import numpy as np

    a = np.abs(np.asarray(mean, np.float64))
    flat = a.reshape(-1)
    per_dim_p99 = np.quantile(a.reshape(-1, a.shape[-1]), 0.99, axis=0)
    return {
        "abs_mean_p50": float(np.quantile(flat, 0.5)), "abs_mean_p99": float(np.quantile(flat, 0.99)),
        "abs_mean_max": float(flat.max()),
        **{f"share_past_{t:g}": float((flat > t).mean()) for t in THRESHOLDS},
        "per_dim_abs_mean_p99": [round(float(x), 3) for x in per_dim_p99],
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pair_arguments(parser, "checkpoint", num_envs=64, steps=256)
    args = parser.parse_args(argv)
    check_pair_arguments(parser, args)

    import jax
    import numpy as np
    import optax

    from sim.networks import networks_for, policy_params
    from sim.rollout import make_rollout
    from sim.scene import ROLES

    metadata, section = pairs_game(args.pair, args.config)  # one env for every pair
    env = section.make(args.num_envs)
    networks = networks_for(env)
    template = policy_params(networks.init(jax.random.PRNGKey(0)))
    rollout = jax.jit(make_rollout(env, networks, args.steps))
    means = jax.jit(lambda p, x: networks.distribution(p, x))
    results = []
    for predator, prey in args.pair:
        params = role_params({"predator": predator, "prey": prey}, metadata, template)
        key_reset, key_run = jax.random.split(jax.random.PRNGKey(args.seed))
        state = env.reset(key_reset, random_start=False)
        _, traj = rollout(params, state, key_run)
        row = {"predator_checkpoint": str(predator), "prey_checkpoint": str(prey)}  # row[role]: its figures
        for role in ROLES:
            mean, log_std = means(params[role], traj.roles[role].actor_obs)
            row[role] = {**mean_stats(mean), "action_std": float(np.exp(np.asarray(log_std)).mean()),
                         "actor_params_norm": float(optax.tree_utils.tree_norm(params[role]["actor"]))}
        results.append(row)
        print(f"{pathlib.Path(predator).name} vs {pathlib.Path(prey).name}:")
        for role in ROLES:
            r = row[role]
            print(f"  {role:8s} |mean| p50 {r['abs_mean_p50']:.2f}  p99 {r['abs_mean_p99']:.2f}  "
                  f"max {r['abs_mean_max']:.1f}  past 1: {r['share_past_1']:.3f}  past 2: {r['share_past_2']:.3f}  "
                  f"past 3: {r['share_past_3']:.3f}  std {r['action_std']:.2f}  |actor| {r['actor_params_norm']:.1f}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(
            {"num_envs": args.num_envs, "steps": args.steps, "seed": args.seed, "game": env.config.sim_version,
             "pairs": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
