"""How fast the entropy bonus grows a role's action std when the reward says little about the
noise (issue 26): the role that is behind, whose instinct reward is nearly flat, or actions past
the env's clip, where noise costs nothing.

    python3 benchmarks/std_drift.py [--iterations 100] [--num-envs 256] [--json F]

The real `ppo.update` (the profile's networks and PPO settings), on a bandit with the rollout's
shapes: observations are noise, the policy samples its actions, and the shaping head's reward is

    r = -beta * mean_j clip(a_j, -C, C)^2 + sigma * N(0, 1)

so beta = 0 is a reward with no signal at all, and beta > 0 pays for small actions, but only
within the clip C. Each arm starts from the same initial policy (std 1.2) and logs the mean
action std after every update.

What it tests. Adam normalises each parameter's step by its gradient's running RMS. On log_std
the entropy bonus is a constant pull (entropy_coef per dimension); the policy gradient with no
signal is noise of RMS ~sqrt(2 / N) for a minibatch of N agent-steps. So the bonus alone moves
log std by about lr * mu / sqrt(mu^2 + sigma_g^2) a step, mu = entropy_coef: set by the bonus
against the minibatch's noise, not by its size alone, and faster with a bigger batch.
`predicted_drift_per_update` is that pull. What the arms measure is the pull less a shrink:
PPO's own update narrows a policy on a silent reward (the entropy-0 arms measure that shrink
alone). On this CPU (2026-12-21, RESULTS.md) pull less shrink matched the 256-env arms, and the
shrink did not fade with a 4x batch.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from services.common.config import load_toml
from services.learner import fused, ppo
from sim.rollout import RoleTrajectory

ARMS = {
    # name: (beta, clip, entropy_coef, num_envs multiplier)
    "flat_reward": (0.0, 1.0, 0.01, 1),
    "flat_reward_entropy_0.001": (0.0, 1.0, 0.001, 1),
    "flat_reward_entropy_0": (0.0, 1.0, 0.0, 1),
    "flat_reward_4x_batch": (0.0, 1.0, 0.01, 4),
    "flat_reward_entropy_0_4x_batch": (0.0, 1.0, 0.0, 4),
    "small_actions_pay_clip_1": (1.0, 1.0, 0.01, 1),
    "small_actions_pay_no_clip": (1.0, 100.0, 0.01, 1),
}


def bandit_trajectory(networks, params, key, horizon, num_envs, beta, clip, sigma):
    """One rollout's worth of a role's side, from the policy `params`, on the bandit above."""
    k_obs, k_critic, k_act, k_noise, k_boot = jax.random.split(key, 5)
    actor_obs = jax.random.normal(k_obs, (horizon, num_envs, networks.actor_obs_size))
    critic_obs = jax.random.normal(k_critic, (horizon, num_envs, networks.critic_obs_size))
    action, log_prob = networks.act(params, actor_obs, k_act)
    shaping = -beta * jnp.mean(jnp.square(jnp.clip(action, -clip, clip)), -1)
    shaping = shaping + sigma * jax.random.normal(k_noise, shaping.shape)
    reward = jnp.stack([shaping, jnp.zeros_like(shaping), jnp.zeros_like(shaping)], -1)
    return RoleTrajectory(actor_obs=actor_obs, critic_obs=critic_obs, action=action, log_prob=log_prob,
                          reward=reward, final_critic_obs=critic_obs,
                          bootstrap_critic_obs=jax.random.normal(k_boot, (num_envs, networks.critic_obs_size)))


def run_arm(networks, cfg: ppo.PPOConfig, horizon, num_envs, iterations, beta, clip, sigma, seed):
    """-> the mean action std after each of `iterations` PPO updates."""
    learner = ppo.init_learner(networks, cfg, jax.random.PRNGKey(seed))
    no_ends = jnp.zeros((horizon, num_envs))

    @jax.jit
    def iteration(learner, key):
        k_traj, k_update = jax.random.split(key)
        traj = bandit_trajectory(networks, learner.params, k_traj, horizon, num_envs, beta, clip, sigma)
        learner, _ = ppo.update(learner, networks, traj, no_ends, no_ends, k_update, cfg)
        return learner, jnp.exp(learner.params["actor"]["params"]["log_std"]).mean()

    stds = []
    key = jax.random.PRNGKey(seed + 1)
    for i in range(iterations):
        learner, std = iteration(learner, jax.random.fold_in(key, i))
        stds.append(float(std))
    return stds


def predicted_drift_per_update(cfg: ppo.PPOConfig, horizon, num_envs):
    """The Adam model above, in log-std per update: lr * mu / sqrt(mu^2 + 2 / N) per SGD step,
    mu = cfg.entropy_coef."""
    n = horizon * num_envs // cfg.minibatches
    mu = cfg.entropy_coef
    return cfg.epochs * cfg.minibatches * cfg.learning_rate * mu / math.sqrt(mu * mu + 2.0 / n)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="a fused profile (default: the built-in defaults)")
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--sigma", type=float, default=1.0, help="the reward's noise (per step)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--arms", nargs="+", choices=sorted(ARMS), default=list(ARMS))
    parser.add_argument("--json")
    args = parser.parse_args(argv)
    if args.num_envs < 1 or args.iterations < 4:  # the slope is fitted over the second half
        parser.error("--num-envs must be >= 1 and --iterations >= 4")

    cfg = load_toml(fused.FusedConfig, args.config, {"train.num_envs": args.num_envs, "env.obs": "privileged"})
    networks = fused.FusedTrainer(cfg).networks
    horizon = cfg.train.horizon
    rows = {}
    print(f"{'arm':>28}  {'beta':>4} {'clip':>5} {'entropy':>7} {'envs':>5}  {'std first':>9} {'std last':>8}  "
          f"{'dlog/update':>11} {'predicted':>9}  {'s':>5}", flush=True)
    for name in args.arms:
        beta, clip, entropy_coef, scale = ARMS[name]
        num_envs = args.num_envs * scale
        # Uncapped: the drift is what the default cap (ppo.max_action_std) stops.
        arm_cfg = dataclasses.replace(cfg.ppo.for_role("prey"), entropy_coef=entropy_coef, max_action_std=None)
        start = time.perf_counter()
        stds = run_arm(networks, arm_cfg, horizon, num_envs, args.iterations, beta, clip, args.sigma, args.seed)
        seconds = time.perf_counter() - start
        # The slope of log std over the second half (after the value head has settled).
        half = len(stds) // 2
        slope = float(np.polyfit(np.arange(half, len(stds)), np.log(stds[half:]), 1)[0])
        predicted = predicted_drift_per_update(arm_cfg, horizon, num_envs) if beta == 0 else None
        rows[name] = {"beta": beta, "clip": clip, "entropy_coef": entropy_coef, "num_envs": num_envs,
                      "std": stds, "dlog_std_per_update": slope, "predicted_dlog_std_per_update": predicted,
                      "seconds": seconds}
        print(f"{name:>28}  {beta:>4.1f} {clip:>5.0f} {entropy_coef:>7.3f} {num_envs:>5}  {stds[0]:>9.3f} "
              f"{stds[-1]:>8.3f}  {slope:>11.5f} {'-' if predicted is None else f'{predicted:.5f}':>9}  "
              f"{seconds:>5.0f}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": jax.devices()[0].device_kind, "jax": jax.__version__,
                       "date": datetime.date.today().isoformat(), "config": args.config,
                       "horizon": horizon, "iterations": args.iterations, "sigma": args.sigma, "seed": args.seed,
                       "ppo": dataclasses.asdict(cfg.ppo), "arms": rows}, f, indent=1)


if __name__ == "__main__":
    main()
