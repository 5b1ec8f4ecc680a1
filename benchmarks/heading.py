"""Which way each robot faces as it runs, and what its instinct term pays it (issue 26: how the
prey evades).

    python3 benchmarks/heading.py --pair PREDATOR PREY [--pair ...] --num-envs 128 --steps 1000 \\
        --json heading.json

The instinct term (sim/rewards.py, eq. 15) is `baseline + a * (exp(sign * lambda * gap_rate) - 1)`,
with a = max(0, v_x / |v_xy|) the head-first factor: 1 running straight ahead, 0 sideways or
backwards. A robot whose gap is moving the wrong way for it loses reward only while it faces its
way of travel; a robot that runs sideways or backwards (a = 0) is paid the baseline whatever the
gap does. This plays each pair from a whole-episode reset (sampled actions, as in training) and
reports per role, over the steps its robot moved faster than --moving-mps: the mean a, the share
of those steps with a < 0.2, the share moving backwards (v_x < 0), and the mean instinct term per
step over all steps; and the share of steps the gap opened. `--set env.KEY=VALUE` plays the
same pair in a changed game: with `env.reward.head_first_gates=gain` the same behaviour (the
physics and the sampled actions do not depend on it) is paid that gate's instinct.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.cross_play import (  # noqa: E402
    add_pair_arguments,
    add_set_argument,
    check_pair_arguments,
    load_pair,
)


def heading_of_pair(env, networks, params, steps: int, seed: int, moving_mps: float) -> dict:
    import jax
    import jax.numpy as jnp

    from sim.env import _robot_state  # the body-frame velocity, as the rewards read it
    from sim.rewards import head_first_factor
    from sim.rollout import act
    from sim.scene import ROLES

    eps = env.config.reward.head_first_eps_mps

    def body_velocity(state, role):
        ids = env.ids.robot(role)
        return jax.vmap(lambda q, v: _robot_state(q, v, ids).lin_vel_body)(state.data.qpos, state.data.qvel)

    def one_step(carry, key):
        state, sums = carry
        actions, _, _, state = act(networks, params, state, key, False)
        before = state.info["prev_distance"]  # this episode's distance so far (a fresh one's spawn)
        state = env.step(state, actions)
        alive = state.done == 0  # a step that ended an episode is not a gap that opened or closed
        sums = dict(sums)
        opened = (state.metrics["distance_m"] > before) & alive
        sums["opened"] = sums["opened"] + jnp.sum(opened)
        sums["alive"] = sums["alive"] + jnp.sum(alive)
        for role in ROLES:
            v = body_velocity(state, role)
            speed = jnp.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2)
            a = jax.vmap(lambda x: head_first_factor(x, eps))(v)
            moving = speed > moving_mps
            sums[f"{role}/moving"] = sums[f"{role}/moving"] + jnp.sum(moving)
            sums[f"{role}/a"] = sums[f"{role}/a"] + jnp.sum(jnp.where(moving, a, 0.0))
            sums[f"{role}/sideways"] = sums[f"{role}/sideways"] + jnp.sum(moving & (a < 0.2))
            sums[f"{role}/backwards"] = sums[f"{role}/backwards"] + jnp.sum(moving & (v[:, 0] < 0))
            sums[f"{role}/instinct"] = sums[f"{role}/instinct"] + jnp.sum(state.metrics[f"reward/{role}/shaping/instinct"])
        return (state, sums), None

    names = ["opened", "alive", *(f"{r}/{k}" for r in ROLES for k in ("moving", "a", "sideways", "backwards",
                                                                      "instinct"))]
    sums0 = {n: jnp.zeros((), jnp.float32) for n in names}

    @jax.jit
    def run(state, key):
        (_, sums), _ = jax.lax.scan(one_step, (state, sums0), jax.random.split(key, steps))
        return sums

    key_reset, key_run = jax.random.split(jax.random.PRNGKey(seed))
    start = time.perf_counter()
    sums = {k: float(v) for k, v in jax.device_get(run(env.reset(key_reset, random_start=False), key_run)).items()}
    total = steps * env.num_envs
    out = {"steps": total, "gap_opened_share": sums["opened"] / max(sums["alive"], 1.0),
           "seconds": time.perf_counter() - start}
    for role in ROLES:
        moving = max(sums[f"{role}/moving"], 1.0)
        out[role] = {"moving_share": sums[f"{role}/moving"] / total, "head_first_mean": sums[f"{role}/a"] / moving,
                     "sideways_share": sums[f"{role}/sideways"] / moving,
                     "backwards_share": sums[f"{role}/backwards"] / moving,
                     "instinct_per_step": sums[f"{role}/instinct"] / total}
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pair_arguments(parser, "checkpoint file (or league blob)", num_envs=128, steps=1000)
    parser.add_argument("--moving-mps", type=float, default=0.5, help="a robot faster than this is moving")
    add_set_argument(parser)  # e.g. the instinct a pair's own behaviour earns under another gate
    args = parser.parse_args(argv)
    check_pair_arguments(parser, args)
    if args.moving_mps < 0:
        parser.error("--moving-mps must not be negative")
    pairs = []
    for predator, prey in args.pair:
        env, networks, params, _, _ = load_pair({"predator": pathlib.Path(predator), "prey": pathlib.Path(prey)},
                                                args.config, args.num_envs, overrides=args.set)
        result = {"predator_checkpoint": predator, "prey_checkpoint": prey, "game": env.config.sim_version,
                  **heading_of_pair(env, networks, params, args.steps, args.seed, args.moving_mps)}
        pairs.append(result)
        print(f"{pathlib.Path(predator).name} vs {pathlib.Path(prey).name}: gap opened on "
              f"{result['gap_opened_share']:.2f} of steps")
        for role in ("predator", "prey"):
            r = result[role]
            print(f"  {role}: moving {r['moving_share']:.2f} of steps; while moving, head-first a "
                  f"{r['head_first_mean']:.2f}, a < 0.2 on {r['sideways_share']:.2f}, backwards on "
                  f"{r['backwards_share']:.2f}; instinct {r['instinct_per_step']:.3f} a step")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps({"num_envs": args.num_envs, "steps": args.steps,
                                                       "moving_mps": args.moving_mps, "pairs": pairs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
