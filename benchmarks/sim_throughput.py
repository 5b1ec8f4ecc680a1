"""Env throughput beside raw `mjx.step` on the same model, in one process on one device.

One env-step = both robots, 4 physics substeps, observations, rewards and auto-reset. The raw
baseline runs the same compiled MJX model for the same 4 substeps with a fixed control and
nothing else. Both run as a `lax.scan` of `--horizon` policy steps (as a rollout does), timed
after a warm-up call that compiles.

    python benchmarks/sim_throughput.py                      # CPU sizes (16, 128)
    python benchmarks/sim_throughput.py --batch-sizes 1024 4096 8192 16384 --json out.json
    python benchmarks/sim_throughput.py --terrains flat constrained    # + ratio to flat per B
    python benchmarks/sim_throughput.py --obs privileged partial_vision full_vision
    python benchmarks/sim_throughput.py --obs privileged full_vision full_vision:bfloat16 full_vision:lidar_only
    python benchmarks/sim_throughput.py --impl jax warp --batch-sizes 4096 16384 65536   # + warp / jax per row
    python benchmarks/sim_throughput.py --impl jax warp warp:warp_staged warp:jax          # Warp's graph modes

A vision row steps the env with its LiDAR (10 x 360 rays per agent) and runs the estimator
forward for both roles every step (what acting costs beyond the policy MLP); its `vs base`
column is the ratio to the privileged row at the same B and terrain, and a `lidar` row times
the LiDAR alone (both agents of every env on a fixed state), in rays/s, and an `estimator` row
the estimator forward alone per PointNet compute dtype (`--estimator-dtypes`) and input
(`--estimator-inputs`: the factored range scan or the [B, K, 7] points), in agent-steps/s.
A vision variant may carry a suffix: `:bfloat16` (or `:float32`) sets the estimator's PointNet
compute dtype (`[env.estimator] point_dtype`) for that row; `:pallas` runs its per-point layers
as one fused kernel (`point_kernel = "pallas"`); `:lidar_only` steps the env with its
LiDAR but skips the estimator forward, which splits a vision row's overhead into the two.

The constrained family runs at difficulty 1 (every slot live: the tallest walls, all clutter);
its raw baseline steps the same per-env models (the layout written into the terrain geoms).

`--impl jax warp` measures each row on MJX's JAX implementation and on MuJoCo Warp through MJX
(`[env] impl`; needs warp-lang), raw baseline included, and adds the `vs jax` column: the warp
row's env-steps/s over the jax row's at the same B, terrain and obs. `warp:MODE` sets
`[env.warp] graph_mode` (who captures each Warp call's CUDA graph).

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


def measure_lidar(batch_size: int, repeats: int, terrain: str = "flat"):
    """Rays/s of the analytic LiDAR alone: both agents of every env, one scan each."""
    from sim import geometry

    env = make_env(terrain, obs="full_vision", num_envs=batch_size, difficulty=1.0 if terrain != "flat" else 0.0)
    state = env.reset(jax.random.PRNGKey(0))

    @jax.jit
    def scan_all(state):
        def one(data, layout):
            boxes = None
            if "centre" in layout:
                boxes = (layout["centre"], geometry.quat_to_mat(layout["quat"]), layout["half"])
            out = []
            for role in ("predator", "prey"):
                r = env.ids.robot(role)
                pos = data.qpos[r.root_qpos : r.root_qpos + 3]
                yaw = geometry.yaw_of_quat(data.qpos[r.root_qpos + 3 : r.root_qpos + 7])
                out.append(env.lidar.scan(role, pos, yaw, data.geom_xpos, data.geom_xmat, boxes)[0])
            return jnp.stack(out)

        return jax.vmap(one)(state.data, state.info["layout"])

    seconds = _time(scan_all, state, repeats=repeats)
    return batch_size * 2 * env.config.lidar.rays / seconds


def estimator_override(**fields) -> dict:
    """make_env's override of [env.estimator] fields (point_dtype, point_kernel)."""
    import dataclasses

    from sim.vision_config import EstimatorConfig

    return {"estimator": dataclasses.replace(EstimatorConfig(), **fields)}


def measure_estimator(batch_size: int, repeats: int, point_dtype: str = "float32", points_input: str = "scan"):
    """Agent-steps/s of the estimator forward alone (both roles of every env on a fixed
    full-vision observation): what acting adds beyond the LiDAR and the policy MLP.
    points_input "scan" feeds the PointNet the factored range scan (what the env's policy side
    does), "points" the [B, K, 7] eq. 9 points (the unfactored first layer, for comparison),
    "pallas" the factored scan through the fused per-point kernel (`point_kernel = "pallas"`)."""
    from sim.networks import networks_for, policy_params

    kernel = "pallas" if points_input == "pallas" else "xla"
    env = make_env("flat", obs="full_vision", num_envs=batch_size,
                   **estimator_override(point_dtype=point_dtype, point_kernel=kernel))
    networks = networks_for(env)
    if points_input == "points":
        networks.vision.encode = jax.vmap(env.lidar.encode_codes)
    elif points_input not in ("scan", "pallas"):
        raise ValueError(f"points_input must be 'scan', 'points' or 'pallas', not {points_input!r}")
    params = policy_params(networks.init(jax.random.PRNGKey(2)))
    state = env.reset(jax.random.PRNGKey(0))

    @jax.jit
    def forward(obs, memory):
        out = []
        for role in ("predator", "prey"):
            role_obs = {k: v for k, v in obs[role].items() if k != "critic"}
            out.append(networks.actor_input(params, role_obs, memory[role])[0])
        return out

    seconds = _time(forward, state.obs, state.info["memory"], repeats=repeats)
    return batch_size * 2 / seconds


VARIANT_SUFFIXES = ("float32", "bfloat16", "lidar_only", "pallas")


def parse_variant(label: str) -> tuple[str, str | None]:
    """'full_vision:bfloat16' -> ('full_vision', 'bfloat16'); a bare obs name has no suffix."""
    obs, _, suffix = label.partition(":")
    if suffix and (obs == "privileged" or suffix not in VARIANT_SUFFIXES):
        raise SystemExit(f"--obs {label!r}: a vision obs takes one of the suffixes {VARIANT_SUFFIXES}, "
                         "privileged none")
    return obs, suffix or None


def impl_override(label: str) -> dict:
    """make_env's overrides for an --impl label: 'jax', 'warp' or 'warp:GRAPH_MODE'."""
    from sim.game_config import WARP_GRAPH_MODES, WarpConfig

    impl, _, mode = label.partition(":")
    if impl not in ("jax", "warp") or (mode and (impl == "jax" or mode not in WARP_GRAPH_MODES)):
        raise SystemExit(f"--impl {label!r}: jax, warp or warp:MODE with MODE one of {WARP_GRAPH_MODES}")
    return {"impl": impl, "warp": WarpConfig(graph_mode=mode or "auto")}


def measure(batch_size: int, horizon: int, repeats: int, terrain: str = "flat", obs: str = "privileged",
            raw_rate: float | None = None, impl: str = "jax"):
    from sim.networks import networks_for, policy_params

    label, (obs, suffix) = obs, parse_variant(obs)
    extra = (estimator_override(point_dtype=suffix) if suffix in ("float32", "bfloat16")
             else estimator_override(point_kernel="pallas") if suffix == "pallas" else {})
    env = make_env(terrain, obs=obs, num_envs=batch_size, difficulty=1.0 if terrain != "flat" else 0.0,
                   **impl_override(impl), **extra)
    networks = networks_for(env)
    params = policy_params(networks.init(jax.random.PRNGKey(2)))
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
            if networks.vision is not None and suffix != "lidar_only":  # both roles' estimator forward
                memory = {}
                for role in ("predator", "prey"):
                    obs_role = {k: v for k, v in s.obs[role].items() if k != "critic"}
                    x, memory[role] = networks.actor_input(params, obs_role, s.info["memory"][role])
                    a = a + 1e-6 * jnp.tanh(x[:, -1:])  # keeps the forward live, moves nothing
                s = s.replace(info={**s.info, "memory": memory})
            elif networks.vision is not None:
                # Nothing in the env's step reads the scan, so without a use XLA drops the LiDAR
                # from the loop (the first lidar_only row, 2026-12-14, read 1.00x privileged).
                for role in ("predator", "prey"):
                    scan = s.obs[role]["lidar"].astype(jnp.float32)
                    a = a + 1e-6 * jnp.tanh(jnp.mean(scan, axis=-1, keepdims=True))
            s = env.step(s, {"predator": a, "prey": a[::-1]})
            return s, s.done.sum()

        state, dones = jax.lax.scan(policy_step, state, jnp.arange(horizon, dtype=jnp.float32))
        return state.data.qpos, dones.sum()

    steps = batch_size * horizon
    # The raw baseline depends only on (B, terrain): measured once, passed in for other obs.
    raw_s = steps / raw_rate if raw_rate else _time(raw_rollout, state.data, repeats=repeats)
    env_s = _time(env_rollout, state, repeats=repeats)
    return {
        "batch_size": batch_size,
        "terrain": terrain,
        "impl": impl,
        "obs": label,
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
    parser.add_argument("--obs", nargs="+", default=["privileged"], help="observation variants")
    parser.add_argument("--impl", nargs="+", default=["jax"],
                        help="MJX implementations to measure each row on ([env] impl): jax, warp, warp:GRAPH_MODE")
    parser.add_argument("--estimator-dtypes", nargs="*", default=["float32", "bfloat16"],
                        help="PointNet compute dtypes for the estimator-alone rows (vision runs only)")
    parser.add_argument("--estimator-inputs", nargs="*", default=["scan"], choices=["scan", "points", "pallas"],
                        help="the estimator-alone rows' PointNet input: the factored range scan (the env's), "
                             "the [B, K, 7] points, and/or the scan through the fused Pallas kernel (float32 only)")
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args(argv)
    for label in args.obs:
        parse_variant(label)  # a bad suffix fails before anything compiles
    for label in args.impl:
        impl_override(label)  # a bad label fails before anything compiles
    if any(label != "jax" for label in args.impl):
        from sim import warp_backend

        if not warp_backend.available():
            raise SystemExit(warp_backend.MISSING)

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
    print(f"{'terrain':>12} {'impl':>19} {'obs':>24} {'B':>6} {'raw mjx.step/s':>15} {'env steps/s':>12} "
          f"{'overhead':>9} {'vs flat':>8} {'vs base':>8} {'vs jax':>7}", flush=True)
    rows = []
    for b in args.batch_sizes:
        flat_rate = {}
        for terrain in args.terrains:
            jax_rate = {}
            for impl in args.impl:
                base_rate = raw_rate = None
                for obs in args.obs:
                    row = measure(b, args.horizon, args.repeats, terrain=terrain, obs=obs, raw_rate=raw_rate,
                                  impl=impl)
                    raw_rate = row["raw_steps_per_s"]
                    first = obs == args.obs[0]
                    if first:
                        base_rate = row["env_steps_per_s"]
                        if terrain == "flat":
                            flat_rate[impl] = row["env_steps_per_s"]
                    if impl == "jax":
                        jax_rate[obs] = row["env_steps_per_s"]
                    row["vs_flat"] = row["env_steps_per_s"] / flat_rate[impl] if impl in flat_rate and first else None
                    row["vs_base"] = row["env_steps_per_s"] / base_rate
                    row["vs_jax"] = row["env_steps_per_s"] / jax_rate[obs] if impl != "jax" and obs in jax_rate else None
                    rows.append(row)
                    ratio = f"{row['vs_flat']:8.2f}" if row["vs_flat"] else f"{'-':>8}"
                    vs_jax = f"{row['vs_jax']:7.2f}" if row["vs_jax"] else f"{'-':>7}"
                    print(
                        f"{terrain:>12} {impl:>19} {obs:>24} {b:6d} {row['raw_steps_per_s']:15.0f} "
                        f"{row['env_steps_per_s']:12.0f} {row['overhead']:9.1%} {ratio} {row['vs_base']:8.2f} {vs_jax}",
                        flush=True,
                    )
            if any(o != "privileged" for o in args.obs):
                rays = measure_lidar(b, args.repeats, terrain)
                rows.append({"batch_size": b, "terrain": terrain, "lidar_rays_per_s": rays})
                print(f"{terrain:>12} {'lidar':>24} {b:6d} {rays:15.3g} rays/s", flush=True)
        if any(o != "privileged" for o in args.obs):
            for dtype in args.estimator_dtypes:
                for points_input in args.estimator_inputs:
                    if points_input == "pallas" and dtype != "float32":
                        continue  # the kernel is float32 only
                    rate = measure_estimator(b, args.repeats, dtype, points_input)
                    rows.append({"batch_size": b, "estimator_point_dtype": dtype, "estimator_input": points_input,
                                 "estimator_agent_steps_per_s": rate})
                    print(f"{'estimator':>12} {dtype + ' ' + points_input:>24} {b:6d} {rate:15.3g} agent-steps/s",
                          flush=True)
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"header": header, "rows": rows}, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
