"""Seconds for the fused trainer's two PPO updates (both roles), sequential vs vmapped over the role
axis (`train.update_roles_together`, issue 30 item 5), on one device, in one process.

    python3 benchmarks/role_updates.py --num-envs 4096 [--config deploy/recipes/fused_gpu.toml] [--json F]

Only the updates are timed, on a batch of random numbers with the rollout's shapes (traced with
jax.eval_shape, never stepped), so the physics neither costs time nor hides the difference.
Settings alternate (off, on, off, on) so that drift on a shared machine shows as spread.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from services.common.config import load_toml
from services.learner import fused
from sim.networks import gaussian_log_prob, policy_params
from sim.scene import ROLES


def random_trajectory(trainer: fused.FusedTrainer, learners, seed: int = 0, done_rate: float = 0.02,
                      terminated_share: float = 1.0):
    """A trajectory of the rollout's shapes and dtypes, of random numbers (floats normal, the rest
    zero), with episodes ending at `done_rate`, `terminated_share` of them terminated (the rest
    truncated)."""
    params_by_role = {role: policy_params(learners[role].params) for role in ROLES}
    state = jax.eval_shape(lambda k: trainer.env.reset(k, level_cap=trainer.env.initial_level), jax.random.PRNGKey(1))
    _, shapes = jax.eval_shape(trainer.rollout, params_by_role, state, jax.random.PRNGKey(2))
    leaves, treedef = jax.tree_util.tree_flatten(shapes)
    rng = np.random.default_rng(seed)
    traj = jax.tree_util.tree_unflatten(treedef, [
        jnp.asarray(rng.normal(size=leaf.shape), leaf.dtype) if jnp.issubdtype(leaf.dtype, jnp.floating)
        else jnp.zeros(leaf.shape, leaf.dtype) for leaf in leaves])
    done = jnp.asarray(rng.random(traj.terminated.shape) < done_rate, jnp.float32)
    # Each role's behaviour log-prob is its own policy's of the random action, as in a real
    # rollout: random ones would put every ratio far from 1, and ppo.target_kl would stop the
    # update before its first step.
    roles = {}
    for role, own in traj.roles.items():
        mean, log_std = trainer.networks.distribution(params_by_role[role], own.actor_obs)
        roles[role] = own.replace(log_prob=gaussian_log_prob(own.action, mean, log_std).astype(own.log_prob.dtype))
    return traj.replace(roles=roles, terminated=done * (rng.random(done.shape) < terminated_share), truncated=done)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="a fused profile (default: the built-in defaults)")
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--obs", default="privileged")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per setting and round")
    parser.add_argument("--rounds", type=int, default=2, help="rounds of (off, on)")
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    if args.num_envs < 1 or args.repeats < 1 or args.rounds < 1:
        parser.error("--num-envs, --repeats and --rounds must be >= 1")

    cfg = load_toml(fused.FusedConfig, args.config, {"train.num_envs": args.num_envs, "env.obs": args.obs})
    trainer = fused.FusedTrainer(cfg)
    learners = trainer.init_learners(jax.random.PRNGKey(0))
    traj = random_trajectory(trainer, learners)
    keys = list(jax.random.split(jax.random.PRNGKey(3), len(ROLES)))
    compiled = {}
    for flag in (False, True):
        t = fused.FusedTrainer.__new__(fused.FusedTrainer)
        t.__dict__.update(trainer.__dict__)
        t.cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, update_roles_together=flag))
        start = time.perf_counter()
        compiled[flag] = jax.jit(t._ppo_updates).lower(learners, traj, keys).compile()
        jax.block_until_ready(compiled[flag](learners, traj, keys))
        print(f"update_roles_together={str(flag).lower()}: compiled in {time.perf_counter() - start:.1f} s", flush=True)

    seconds = {False: [], True: []}
    for _ in range(args.rounds):
        for flag in (False, True):
            for _ in range(args.repeats):
                start = time.perf_counter()
                jax.block_until_ready(compiled[flag](learners, traj, keys))
                seconds[flag].append(time.perf_counter() - start)
    rows = {}
    for flag, times in seconds.items():
        name = f"update_roles_together={str(flag).lower()}"
        rows[name] = {"median_s": float(np.median(times)), "min_s": float(np.min(times)),
                      "max_s": float(np.max(times)), "calls": len(times)}
        print(f"{name:>34}  median {rows[name]['median_s']:.4f} s  (min {rows[name]['min_s']:.4f}, "
              f"max {rows[name]['max_s']:.4f}, {len(times)} calls)")
    ratio = rows["update_roles_together=true"]["median_s"] / rows["update_roles_together=false"]["median_s"]
    print(f"vmapped / sequential: {ratio:.3f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": jax.devices()[0].device_kind, "jax": jax.__version__,
                       "date": datetime.date.today().isoformat(), "num_envs": args.num_envs,
                       "horizon": cfg.train.horizon, "obs": args.obs, "config": args.config,
                       "rows": rows, "vmapped_over_sequential": ratio}, f, indent=1)


if __name__ == "__main__":
    main()
