"""Seconds per fused-trainer iteration (rollout + both roles' PPO and estimator updates) for
several settings, in one process on one device, so the settings compare.

    python3 benchmarks/fused_iteration.py --obs full_vision --num-envs 4096 \\
        --settings "" estimator.train_fraction=0.25 env.estimator.point_dtype=bfloat16

Each setting is a comma-separated list of profile overrides (key=value, TOML values) applied
on top of --config; "" is the profile as it is. Prints one row per setting: compile seconds,
seconds per iteration (median of --iterations after two compiling ones) and env-steps/s.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import time
import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def split_top_level(text: str) -> list[str]:
    """'a=1,b=[1.0,2.0],c="x,y"' -> ['a=1', 'b=[1.0,2.0]', 'c="x,y"']: commas inside a TOML
    array or string do not split."""
    parts, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return parts + [text[start:]]


def parse_setting(text: str) -> dict:
    overrides = {}
    for item in filter(None, (part.strip() for part in split_top_level(text))):
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"setting {item!r}: expected key=value")
        try:
            overrides[key] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            overrides[key] = value  # a bare word: a string
    return overrides


def compiled(cfg):
    """A fresh fused trainer for `cfg` after two iterations (the first compiles, the second
    checks that nothing recompiles) -> (trainer, (learners, estimator opt, env state), compile s)."""
    import jax

    from services.learner import fused

    trainer = fused.FusedTrainer(cfg)
    learners = trainer.init_learners(jax.random.PRNGKey(0))
    opt = trainer.init_estimator_optimizers(learners)
    state = trainer.env.reset(jax.random.PRNGKey(1))
    t0 = time.perf_counter()
    for i in range(2):
        learners, opt, state, metrics = trainer.iteration_fn(learners, opt, state, jax.random.PRNGKey(10 + i))
    jax.block_until_ready(metrics)
    return trainer, (learners, opt, state), time.perf_counter() - t0


def measure(config, overrides: dict, iterations: int) -> dict:
    import jax

    from services.common.config import load_toml
    from services.learner import fused

    cfg = load_toml(fused.FusedConfig, config, {"train.checkpoint_every": 10**9, **overrides})
    trainer, (learners, opt, state), compile_s = compiled(cfg)
    times = []
    for i in range(iterations):
        t = time.perf_counter()
        learners, opt, state, metrics = trainer.iteration_fn(learners, opt, state, jax.random.PRNGKey(100 + i))
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - t)
    per_iteration = statistics.median(times)
    return {"compile_s": compile_s, "s_per_iteration": per_iteration,
            "env_steps_per_s": trainer.env_steps_per_iteration / per_iteration}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="a fused profile (default: the built-in defaults)")
    parser.add_argument("--obs", help="env.obs (default: the profile's, else full_vision)")
    parser.add_argument("--terrain", help="env.terrain (default: the profile's)")
    parser.add_argument("--num-envs", type=int, help="train.num_envs (default: the profile's, else 16)")
    parser.add_argument("--iterations", type=int, default=5, help="timed iterations per setting")
    parser.add_argument("--settings", nargs="+", default=[""], help='override lists, e.g. "" estimator.train_fraction=0.25')
    parser.add_argument("--json")
    args = parser.parse_args(argv)

    import jax

    if args.config is None:  # the built-in defaults are privileged at 4096 envs: a small vision run instead
        args.obs, args.num_envs = args.obs or "full_vision", args.num_envs or 16
    given = {"env.obs": args.obs, "env.terrain": args.terrain, "train.num_envs": args.num_envs}
    base = {k: v for k, v in given.items() if v is not None}
    device = jax.devices()[0]
    print(json.dumps({"device": getattr(device, "device_kind", str(device)), "jax": jax.__version__,
                      "date": time.strftime("%Y-%m-%d"), **base}), flush=True)
    print(f"{'setting':>48} {'compile s':>10} {'s/iter':>8} {'env-steps/s':>12}", flush=True)
    rows = []
    for text in args.settings:
        row = {"setting": text or "(profile)", **measure(args.config, {**base, **parse_setting(text)}, args.iterations)}
        rows.append(row)
        print(f"{row['setting']:>48} {row['compile_s']:10.1f} {row['s_per_iteration']:8.3f} "
              f"{row['env_steps_per_s']:12.0f}", flush=True)
        if args.json:
            pathlib.Path(args.json).write_text(json.dumps({**base, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()
