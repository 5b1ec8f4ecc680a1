"""Env throughput beside raw `mjx.step` on the same model, in one process on one device.

One env-step = both robots, 4 physics substeps, observations, rewards and auto-reset. The raw
baseline runs the same compiled MJX model for the same 4 substeps with a fixed control and
nothing else. Both run as a `lax.scan` of `--horizon` policy steps (as a rollout does), timed
after a warm-up call that compiles.

    python benchmarks/sim_throughput.py                      # CPU sizes (16, 128)
    python benchmarks/sim_throughput.py --batch-sizes 1024 4096 8192 16384 --json out.json
    python benchmarks/sim_throughput.py --terrains flat constrained    # + ratio to flat per B

The constrained family runs at difficulty 1 (every slot live: the tallest walls, all clutter);
its raw baseline steps the same per-env models (the layout written into the terrain geoms).

Prints one table row per batch size, as soon as it is measured.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent.parent))

from sim.mjx_import import mjx  # noqa: E402

from sim import make_env  # noqa: E402


def _time(fn, *args, repeats):
    out = fn(*args)
    jax.block_until_ready(out)  # compile + first run
    start = time.perf_counter()
    for _ in range(repeats):
        out = fn(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - start) / repeats


def measure(batch_size: int, horizon: int, repeats: int, terrain: str = "flat", obs: str = "privileged"):
    env = make_env(terrain, obs=obs, num_envs=batch_size, difficulty=1.0 if terrain != "flat" else 0.0)
    state = env.reset(jax.random.PRNGKey(0))
    substeps = env.config.substeps
    model = env.model
    layout = state.info["layout"]

    def step_one(lay, d):
        return mjx.step(env.terrain.apply(model, lay), d)

    @jax.jit
    def raw_rollout(data):
        def policy_step(d, _):
            def substep(d, _):
                if terrain == "flat":
                    return jax.vmap(mjx.step, in_axes=(None, 0))(model, d), None
                return jax.vmap(step_one)(layout, d), None

            d, _ = jax.lax.scan(substep, d, None, length=substeps)
            return d, None

        data, _ = jax.lax.scan(policy_step, data, None, length=horizon)
        return data.qpos

    phase = jax.random.uniform(jax.random.PRNGKey(1), (batch_size, 12), maxval=6.28)

    @jax.jit
    def env_rollout(state):
        def policy_step(s, t):
            # A cheap, state-independent gait-like action so the robots move and episodes end.
            a = 0.5 * jnp.sin(0.3 * t + phase)
            s = env.step(s, {"predator": a, "prey": a[::-1]})
            return s, s.done.sum()

        state, dones = jax.lax.scan(policy_step, state, jnp.arange(horizon, dtype=jnp.float32))
        return state.data.qpos, dones.sum()

    raw_s = _time(raw_rollout, state.data, repeats=repeats)
    env_s = _time(env_rollout, state, repeats=repeats)
    steps = batch_size * horizon
    return {
        "batch_size": batch_size,
        "terrain": terrain,
        "obs": obs,
        "raw_steps_per_s": steps / raw_s,
        "env_steps_per_s": steps / env_s,
        "overhead": env_s / raw_s - 1.0,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[16, 128])
    parser.add_argument("--horizon", type=int, default=32, help="policy steps per timed rollout")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--terrains", nargs="+", default=["flat"], help="terrain families, e.g. flat constrained")
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args(argv)

    import mujoco

    device = jax.devices()[0]
    header = {
        "device": getattr(device, "device_kind", str(device)),
        "platform": device.platform,
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "mujoco_mjx": __import__("importlib.metadata").metadata.version("mujoco-mjx"),
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d"),
        "horizon": args.horizon,
    }
    print(json.dumps(header), flush=True)
    print(f"{'terrain':>12} {'B':>6} {'raw mjx.step/s':>15} {'env steps/s':>12} {'overhead':>9} {'vs flat':>8}", flush=True)
    rows = []
    for b in args.batch_sizes:
        flat_rate = None
        for terrain in args.terrains:
            row = measure(b, args.horizon, args.repeats, terrain=terrain)
            if terrain == "flat":
                flat_rate = row["env_steps_per_s"]
            row["vs_flat"] = row["env_steps_per_s"] / flat_rate if flat_rate else None
            rows.append(row)
            ratio = f"{row['vs_flat']:8.2f}" if row["vs_flat"] else f"{'-':>8}"
            print(
                f"{terrain:>12} {b:6d} {row['raw_steps_per_s']:15.0f} {row['env_steps_per_s']:12.0f} "
                f"{row['overhead']:9.1%} {ratio}",
                flush=True,
            )
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"header": header, "rows": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
