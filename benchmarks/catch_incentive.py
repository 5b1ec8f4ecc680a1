"""What a catch is worth to the predator, against what it ends (issue 26: why the prey wins).

    python3 benchmarks/catch_incentive.py --pair PREDATOR.ckpt PREY.ckpt [--pair ...] \\
        [--num-envs 128] [--steps 1000] [--json out.json]

A catch ends the episode. It pays the predator `catch` x dt x time-to-go (50 x 0.02 x (T - t)/T
by default: at most 1.0), and after it the predator's reward stream stops. That stream is never
negative: the instinct term carries the `1 +` baseline, and Appendix B's only_positive_rewards
clips the dense part at 0. So a catch pays off only where it is worth more than the predator's
own value of going on, V(s). This reads both off a pair of learner checkpoints (which hold the
critic; league blobs do not): each pair plays `--steps` sampled policy steps from fresh resets,
and for every step that did not end the episode it bins, by the robots' planar distance, the
predator's value of the state it reached (the sum of its three heads) against the catch it would
have been paid there. A ratio V / catch above 1 near the capture radius (0.55 m) says the
critic prefers the chase to the catch. V is also shown by head (shaping, sparse events,
regularization): the shaping head holds the chase's worth, the `1 +` baseline's part included. The prey's value is shown beside it: for the prey the
same end is a loss (its caught penalty plus V).

The value is checked against the returns the rollout itself paid (the discounted sum of the
rewards to the episode's end or the rollout's, bootstrapped there with V): `return` beside `V`.
Checkpoints: a learner's `step-*.ckpt` or a fused trainer's `iter-*.<role>.ckpt`.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.cross_play import add_pair_arguments, check_pair_arguments, pairs_game, role_params  # noqa: E402

DISTANCE_BINS_M = (0.55, 0.8, 1.0, 1.5, 2.0, 3.0, 5.0, float("inf"))


def discounted_returns(rewards, terminated, truncated, final_values, bootstrap, gamma):
    """rewards [T, B]; terminated [T, B] (the step ended its episode: nothing after it); truncated
    [T, B] (a timeout: the step's own state, worth final_values [T, B], goes on); bootstrap [B] (V
    after the last step) -> [T, B] the discounted return from each step's reward on, within its
    episode, as the learner's GAE bootstraps it."""
    import numpy as np

    out = np.zeros_like(rewards)
    carry = bootstrap.astype(rewards.dtype)
    for t in range(rewards.shape[0] - 1, -1, -1):
        after = np.where(terminated[t], 0.0, np.where(truncated[t], final_values[t], carry))
        carry = rewards[t] + gamma * after
        out[t] = carry
    return out


def episode_steps_done(done, start=0):
    """done [T, B] -> [T, B] the policy steps each lane's episode has run after each step (1 after
    its first step; the step that ends an episode counts in it)."""
    import numpy as np

    steps = np.zeros(done.shape, np.int64)
    current = np.full(done.shape[1], start, np.int64)
    for t in range(done.shape[0]):
        current = current + 1
        steps[t] = current
        current = np.where(done[t], 0, current)
    return steps


def first_episodes(distance, done, caught, near_m: float = 1.0) -> dict:
    """Each lane's first episode (to its first end, or the rollout's): how many came within
    `near_m` of the prey, and how many of those ended in a catch. distance, done, caught: [T, B]."""
    import numpy as np

    ended_before = np.cumsum(done, axis=0) - done  # ends before each step
    first = ended_before == 0  # the steps of each lane's first episode
    came_near = ((distance < near_m) & first).any(axis=0)
    was_caught = (caught & first).any(axis=0)
    return {"near_m": near_m, "lanes": int(distance.shape[1]), "came_near": int(came_near.sum()),
            "came_near_and_caught": int((came_near & was_caught).sum())}


def binned(distance, columns: dict, bins=DISTANCE_BINS_M) -> list[dict]:
    """Rows per distance bin [lo, hi): the count and each column's mean."""
    rows = []
    for lo, hi in zip((0.0,) + bins[:-1], bins):
        mask = (distance >= lo) & (distance < hi)
        n = int(mask.sum())
        row = {"distance_m": [lo, hi], "steps": n}
        for name, values in columns.items():
            row[name] = float(values[mask].mean()) if n else None
        rows.append(row)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pair_arguments(parser, "learner checkpoint", num_envs=128, steps=1000)
    parser.add_argument("--gamma", type=float, default=0.99, help="the discount of the returns shown beside V")
    args = parser.parse_args(argv)
    check_pair_arguments(parser, args)
    if not 0.0 < args.gamma <= 1.0:
        parser.error("--gamma must be in (0, 1]")

    import jax
    import numpy as np

    from sim.networks import VALUE_HEADS, networks_for
    from sim.outcome import Outcome
    from sim.rollout import make_rollout
    from sim.scene import ROLES

    metadata, section = pairs_game(args.pair, args.config)
    env = section.make(args.num_envs)
    networks = networks_for(env)
    template = networks.init(jax.random.PRNGKey(0))  # actor and critic, with their normalisers
    wanted = {k: template[k] for k in ("actor", "actor_normalizer", "critic", "critic_normalizer")}
    rollout = jax.jit(make_rollout(env, networks, args.steps))
    value = jax.jit(lambda p, x: networks.value(p, x))
    dt = env.ctrl_dt_s if env.config.reward.scale_by_dt else 1.0
    catch_weight = env.config.reward.predator.catch
    caught_weight = env.config.reward.prey.caught
    episode = env.config.episode_steps
    results = []
    for predator, prey in args.pair:
        params = role_params({"predator": predator, "prey": prey}, metadata, wanted,
                             " (a league blob holds no critic: give a learner checkpoint)")
        key_reset, key_run = jax.random.split(jax.random.PRNGKey(args.seed))
        state = env.reset(key_reset, random_start=False)
        _, traj = rollout(params, state, key_run)
        terminated = np.asarray(traj.terminated) > 0
        truncated = (np.asarray(traj.truncated) > 0) & ~terminated
        done = terminated | truncated
        outcome = np.asarray(traj.outcome)
        distance = np.asarray(traj.metrics["distance_m"])
        time_to_go = (episode - episode_steps_done(done)) / episode  # after each step, as the env pays it
        going_on = ~done
        row = {"predator_checkpoint": str(predator), "prey_checkpoint": str(prey), "episodes_ended": int(done.sum()),
               "caught": int((outcome == Outcome.CAUGHT).sum()),
               "first_episodes": first_episodes(distance, done, outcome == Outcome.CAUGHT)}
        for role in ROLES:
            t = traj.roles[role]
            heads_next = np.asarray(value(params[role], t.final_critic_obs))  # [T, B, 3] of the state each step reached
            v_next = heads_next.sum(-1)
            v_before = np.asarray(value(params[role], t.critic_obs)).sum(-1)
            bootstrap = np.asarray(value(params[role], t.bootstrap_critic_obs)).sum(-1)
            rewards = np.asarray(t.reward).sum(-1)
            returns = discounted_returns(rewards, terminated, truncated, v_next, bootstrap, args.gamma)
            # The return from the next step on, for the steps that went on (what V(s') predicts).
            next_returns = np.concatenate([returns[1:], bootstrap[None]], 0)
            columns = {"value": v_next, "return": next_returns,
                       **{f"value_{head}": heads_next[..., i] for i, head in enumerate(VALUE_HEADS)}}
            if role == "predator":
                columns["catch_pay"] = catch_weight * dt * time_to_go
            else:
                columns["caught_pay"] = np.full_like(v_next, caught_weight * dt)
            table = binned(distance[going_on], {k: v[going_on] for k, v in columns.items()})
            caught = outcome == Outcome.CAUGHT
            row[role] = {
                "by_distance": table,
                "at_catches": {  # the step that ended in a catch: the value before it, the reward it paid
                    "n": int(caught.sum()),
                    "value_before": float(v_before[caught].mean()) if caught.any() else None,
                    "reward": float(rewards[caught].mean()) if caught.any() else None,
                },
                "mean_reward_per_step": float(rewards[~done].mean()),
            }
        results.append(row)
        print(f"{pathlib.Path(predator).name} vs {pathlib.Path(prey).name}: {row['episodes_ended']} episodes "
              f"ended, {row['caught']} caught; predator mean reward {row['predator']['mean_reward_per_step']:.3f} "
              f"a step, prey {row['prey']['mean_reward_per_step']:.3f}")
        print("  distance m   | steps  | predator V  return  catch pays  V/catch | prey V  return")
        for p_row, q_row in zip(row["predator"]["by_distance"], row["prey"]["by_distance"]):
            lo, hi = p_row["distance_m"]
            if not p_row["steps"]:
                continue
            ratio = p_row["value"] / p_row["catch_pay"] if p_row["catch_pay"] else float("inf")
            print(f"  {lo:4.2f}-{hi:<6.2f} | {p_row['steps']:6d} | {p_row['value']:9.2f} {p_row['return']:7.2f} "
                  f"{p_row['catch_pay']:10.3f} {ratio:8.1f} | {q_row['value']:6.2f} {q_row['return']:7.2f}")
        print("  the predator's V by head (" + " / ".join(VALUE_HEADS) + "):")
        for p_row in row["predator"]["by_distance"]:
            if p_row["steps"]:
                lo, hi = p_row["distance_m"]
                print(f"  {lo:4.2f}-{hi:<6.2f} | " + " / ".join(f"{p_row['value_' + h]:6.2f}" for h in VALUE_HEADS))
        fe = row["first_episodes"]
        print(f"  first episodes: {fe['came_near']} of {fe['lanes']} came within {fe['near_m']} m of the prey, "
              f"{fe['came_near_and_caught']} of those ended in a catch")
        c = row["predator"]["at_catches"]
        if c["n"]:
            print(f"  at the {c['n']} catches: predator V before {c['value_before']:.2f}, paid {c['reward']:.3f}; "
                  f"prey V before {row['prey']['at_catches']['value_before']:.2f}, "
                  f"paid {row['prey']['at_catches']['reward']:.3f}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(
            {"num_envs": args.num_envs, "steps": args.steps, "seed": args.seed, "gamma": args.gamma,
             "game": env.config.sim_version, "dt": dt, "catch_weight": catch_weight, "pairs": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
