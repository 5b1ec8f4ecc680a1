"""The fused point kernel's forward alone against the XLA path's maths, at the card's shapes, for
several chunk sizes and warp counts (issue 30, item 4).

    python3 benchmarks/point_kernel_sweep.py --chunks 32 64 128 --warps 4 8 --json $OUT/point_kernel.json

On sm_90 the kernel as built (128-point chunks, 4 warps) uses 207 registers a thread: 2 blocks,
8 warps an SM. Smaller chunks and more warps cut the registers (benchmarks/card_lowering.py),
and this times whether that pays: on an H100 it did not (2026-12-22, RESULTS.md: 128 and 4 are
the fastest, 6.0x the XLA maths). The default shapes are the full-vision rollout step at 4096
envs: 8192 agents x 3600 rays, 32 -> 64 channels. Inputs are random, and the same for every
variant. Each row is one variant: compile seconds, the median of --repeats timed calls, its speed
against the XLA row, and its largest difference from the XLA row (1.4e-6 at most on the H100).
On CPU the kernel runs in Pallas's interpreter, so the times mean nothing there: keep the shapes
small.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def inputs(agents: int, points: int, c1: int, c2: int, seed: int = 0):
    import jax
    import jax.numpy as jnp

    k = jax.random.split(jax.random.PRNGKey(seed), 4)
    rho = jax.random.uniform(k[0], (agents, points), jnp.float32)  # ranges, normalised to [0, 1]
    slope = jax.random.normal(k[1], (points, c1), jnp.float32)
    fixed = 0.1 * jax.random.normal(k[2], (points, c1), jnp.float32)
    w = jax.random.normal(k[3], (c1, c2), jnp.float32) / c1 ** 0.5
    return rho, slope, fixed, w, jnp.zeros(c2), jnp.ones(c2), jnp.zeros(c2)


def time_variant(fn, args, repeats: int) -> tuple[float, list[float], object]:
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))  # compiles
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return compile_s, times, out


def sweep(agents: int, points: int, c1: int, c2: int, chunks, warps, repeats: int, eps: float = 1e-6) -> dict:
    import jax
    import numpy as np

    from sim import point_kernel

    args = inputs(agents, points, c1, c2)
    rows = []
    compile_s, times, ref = time_variant(jax.jit(lambda *a: point_kernel.reference(*a, eps)), args, repeats)
    xla_ms = 1e3 * statistics.median(times)
    rows.append({"variant": "xla", "compile_s": compile_s, "median_ms": xla_ms, "min_ms": 1e3 * min(times),
                 "speed_vs_xla": 1.0, "max_abs_diff": 0.0})
    print(f"{'xla':<26} compile {compile_s:6.1f} s  median {xla_ms:9.3f} ms", flush=True)
    for chunk in chunks:
        for num_warps in warps:
            name = f"pallas chunk {chunk} warps {num_warps}"
            fn = jax.jit(lambda *a, c=chunk, nw=num_warps: point_kernel.fused(*a, eps, chunk_points=c,
                                                                                 num_warps=nw))
            try:
                compile_s, times, out = time_variant(fn, args, repeats)
            except Exception as error:  # noqa: BLE001 - a variant Triton refuses is a row, not the end
                rows.append({"variant": name, "chunk": chunk, "num_warps": num_warps,
                             "error": f"{type(error).__name__}: {error}".splitlines()[0][:300]})
                print(f"{name:<26} FAILED: {rows[-1]['error']}", flush=True)
                continue
            ms = 1e3 * statistics.median(times)
            diff = float(np.max(np.abs(np.asarray(out) - np.asarray(ref))))
            rows.append({"variant": name, "chunk": chunk, "num_warps": num_warps, "compile_s": compile_s,
                         "median_ms": ms, "min_ms": 1e3 * min(times), "speed_vs_xla": xla_ms / ms,
                         "max_abs_diff": diff})
            print(f"{name:<26} compile {compile_s:6.1f} s  median {ms:9.3f} ms  {xla_ms / ms:5.2f}x xla  "
                  f"max |diff| {diff:.2e}", flush=True)
    return {"backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()], "jax": jax.__version__,
            "shape": {"agents": agents, "points": points, "c1": c1, "c2": c2}, "repeats": repeats, "rows": rows}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=8192, help="both roles' lanes (2 x envs)")
    parser.add_argument("--points", type=int, default=3600, help="rays a scan")
    parser.add_argument("--channels", type=int, nargs=2, default=(32, 64), metavar=("C1", "C2"))
    parser.add_argument("--chunks", type=int, nargs="+", default=[32, 64, 128])
    parser.add_argument("--warps", type=int, nargs="+", default=[4, 8])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--json", type=pathlib.Path)
    args = parser.parse_args(argv)
    powers = lambda xs: all(x >= 1 and x & (x - 1) == 0 for x in xs)  # noqa: E731
    if not powers(args.chunks) or min(args.chunks) < 16:
        parser.error(f"--chunks {args.chunks}: each a power of two, at least 16 (Triton's smallest product)")
    if not powers(args.warps):
        parser.error(f"--warps {args.warps}: each a power of two")
    if not powers(args.channels):
        parser.error(f"--channels {args.channels}: powers of two, as the kernel needs")
    if args.agents < 1 or args.points < 1 or args.repeats < 1:
        parser.error("--agents, --points and --repeats must be >= 1")
    report = sweep(args.agents, args.points, *args.channels, args.chunks, args.warps, args.repeats)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0 if all("error" not in r for r in report["rows"]) else 1


if __name__ == "__main__":
    sys.exit(main())
