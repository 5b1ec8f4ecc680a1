"""The same game on MJX's two implementations (issue 30): `[env] impl = "jax"` against "warp".

Both envs start from the same reset (the same key, whole episodes) and take the same actions for
`--steps` policy steps: a fixed random sequence (`--action-std` around the standing pose; 0 keeps
them standing). Per step it compares the trunks' positions (both robots of every env), and at the
end the outcome counts of the episodes that ended. Physics is chaotic, so
trajectories part after a while even when both are right: the report gives when (the first step
any trunk is `--tolerance-m` apart) and by how much, rather than a pass or fail.

    python benchmarks/warp_equivalence.py                                  # CPU: 4 envs, 200 steps
    python benchmarks/warp_equivalence.py --num-envs 1024 --terrain constrained --json out.json

Needs warp-lang (the `warp` extra; CPU runs need its full wheel, with warp-clang). It also
reports how full Warp's buffers got (`[env.warp]` sizes them).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from sim import make_env, warp_backend  # noqa: E402
from sim.outcome import Outcome  # noqa: E402


def trunks(env, state):
    """[B, 2, 3]: both robots' trunk positions."""
    qpos = state.data.qpos
    return jnp.stack([qpos[:, r.root_qpos : r.root_qpos + 3] for r in (env.ids.predator, env.ids.prey)], 1)


def run(impl: str, args, actions):
    env = make_env(args.terrain, obs=args.obs, num_envs=args.num_envs, impl=impl, difficulty=args.difficulty)
    state = env.reset(jax.random.PRNGKey(args.seed), random_start=False)

    def body(state, a):
        state = env.step(state, {"predator": a[0], "prey": a[1]})
        normal, tangential, _ = env._geom_contact_forces(state.data)
        out = (trunks(env, state), state.outcome, state.done, jnp.stack([normal, tangential], -1))
        if impl == "warp":
            u = warp_backend.usage(state.data)
            out = out + (u["contacts"], u["max_rows"])
        return state, out

    start = time.perf_counter()
    first = jax.jit(lambda s: trunks(env, s))(state)
    _, out = jax.jit(lambda s, a: jax.lax.scan(body, s, a))(state, actions)
    jax.block_until_ready(out)
    seconds = time.perf_counter() - start
    usage = None
    if impl == "warp":
        sizes = warp_backend.usage(state.data)  # the buffers' sizes, from the data itself
        usage = {"contacts_max": int(np.max(out[4])), "naconmax": sizes["naconmax"],
                 "rows_max": int(np.max(out[5])), "njmax": sizes["njmax"]}
    return np.asarray(first), [np.asarray(x) for x in out[:4]], seconds, usage


def outcome_counts(outcomes, dones):
    names = {int(o): o.name for o in Outcome}
    ended = outcomes[dones > 0]
    return {names[int(c)]: int(n) for c, n in zip(*np.unique(ended, return_counts=True))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--terrain", default="flat")
    parser.add_argument("--difficulty", type=float, default=0.0)
    parser.add_argument("--obs", default="privileged")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--action-std", type=float, default=0.3)
    parser.add_argument("--tolerance-m", type=float, default=0.01)
    parser.add_argument("--json", help="write the report here")
    args = parser.parse_args(argv)
    if not warp_backend.available():
        print(warp_backend.MISSING, file=sys.stderr)
        return 2
    key = jax.random.PRNGKey(args.seed + 1)
    actions = args.action_std * jax.random.normal(key, (args.steps, 2, args.num_envs, 12))
    actions = jnp.clip(actions, -1.0, 1.0)
    report = {"device": str(jax.devices()[0]), "platform": platform.node(), "jax": jax.__version__,
              **{k: getattr(args, k) for k in ("num_envs", "steps", "terrain", "difficulty", "obs", "seed",
                                                 "action_std", "tolerance_m")}}
    runs = {impl: run(impl, args, actions) for impl in ("jax", "warp")}
    (first_j, (traj_j, out_j, done_j, force_j), s_j, _), (first_w, (traj_w, out_w, done_w, force_w), s_w, usage) = (
        runs["jax"], runs["warp"])
    gap = np.linalg.norm(traj_j - traj_w, axis=-1)  # [T, B, 2]
    per_step = gap.max(axis=(1, 2))
    apart = np.nonzero(per_step > args.tolerance_m)[0]
    report.update({
        "reset_gap_m": float(np.abs(first_j - first_w).max()),
        "trunk_gap_m": {f"step_{t}": float(per_step[t - 1]) for t in (1, 10, 50, 100, 200) if t <= args.steps},
        "trunk_gap_median_m": {f"step_{t}": float(np.median(gap[t - 1])) for t in (1, 10, 50, 100, 200)
                               if t <= args.steps},
        "first_step_apart": int(apart[0]) + 1 if apart.size else None,
        # While the trajectories still agree, the per-geom contact forces the rewards read
        # ([normal, tangential] summed per geom) should too: max |jax - warp| over geoms and envs,
        # and the batch's total normal force for scale.
        "contact_force_gap_n": {f"step_{t}": [float(x) for x in np.abs(force_j[t - 1] - force_w[t - 1]).max((0, 1))]
                                for t in (1, 2, 5, 10) if t <= args.steps},
        "total_normal_force_n": {f"step_{t}": [float(force_j[t - 1][..., 0].sum()), float(force_w[t - 1][..., 0].sum())]
                                 for t in (1, 2, 5, 10) if t <= args.steps},
        "episodes_ended": {"jax": int(done_j.sum()), "warp": int(done_w.sum())},
        "outcomes": {"jax": outcome_counts(out_j, done_j), "warp": outcome_counts(out_w, done_w)},
        "same_outcome_step_fraction": float(np.mean(out_j == out_w)),
        "seconds_with_compile": {"jax": round(s_j, 1), "warp": round(s_w, 1)},
        "warp_buffers": usage,
    })
    text = json.dumps(report, indent=2)
    print(text)
    if args.json:
        pathlib.Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
