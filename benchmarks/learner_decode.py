"""CPU time a learner spends on each trajectory message before its update: wire decode (checksum,
finite check, shapes), the compact trajectory, and joining `trajectories_per_update` of them.

    python benchmarks/learner_decode.py                      # a 4096-env x 32-step trajectory
    python benchmarks/learner_decode.py --num-envs 1024 --join 4 --repeats 5

The message is random data with the shapes and dtypes an actor sends for the privileged
observation (the same ~239 B per agent-step). Prints one line per repeat, then the medians.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from services.common import wire
from services.learner.service import _concat
from sim import compact, observations
from sim.env import ROLE_ONE_HOT


def trajectory_message(num_envs: int, horizon: int, truncated: int = 64) -> tuple[bytes, compact.Layout]:
    layout = compact.Layout(observations.ObservationConfig(), "privileged", ROLE_ONE_HOT["prey"])
    F, H, T, B = layout.num_features, layout.history_len, horizon, num_envs
    rng = np.random.default_rng(0)
    arrays = {
        "features": rng.standard_normal((T, B, F)).astype(np.float16),
        "history0": rng.standard_normal((B, H - 1, 33)).astype(np.float16),
        "action": rng.standard_normal((T, B, 12)).astype(np.float16),
        "log_prob": rng.standard_normal((T, B)).astype(np.float32),
        "reward": rng.standard_normal((T, B, 3)).astype(np.float16),
        "flags": np.zeros((T, B), np.uint8),
        "bootstrap_features": rng.standard_normal((B, F)).astype(np.float16),
        "truncated_index": np.arange(truncated, dtype=np.int32),
        "truncated_features": rng.standard_normal((truncated, F)).astype(np.float16),
    }
    print(f"{compact.bytes_per_agent_step(arrays, T, B):.1f} B per agent-step", flush=True)
    return wire.encode(wire.Message("trajectory", "prey", arrays, param_version=1, actor_id="bench")), layout


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=4096)
    parser.add_argument("--horizon", type=int, default=32)
    parser.add_argument("--join", type=int, default=2, help="trajectories per update")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    payload, layout = trajectory_message(args.num_envs, args.horizon)
    print(f"message: {len(payload) / 1e6:.1f} MB", flush=True)
    decode_ms, join_ms = [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        msg = wire.decode(payload, expect_kind="trajectory")
        c = compact.from_arrays(msg.arrays, layout, max_truncated=256)
        t1 = time.perf_counter()
        _concat([(c, None)] * args.join)
        t2 = time.perf_counter()
        decode_ms.append(1e3 * (t1 - t0))
        join_ms.append(1e3 * (t2 - t1))
        print(f"decode {decode_ms[-1]:.1f} ms   join {args.join}: {join_ms[-1]:.1f} ms", flush=True)
    d, j = statistics.median(decode_ms), statistics.median(join_ms)
    print(f"median: decode {d:.1f} ms per trajectory; per update of {args.join}: "
          f"{args.join * d + j:.1f} ms ({args.join} decodes + the join)")


if __name__ == "__main__":
    main()
