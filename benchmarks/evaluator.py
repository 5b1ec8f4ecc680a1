"""Wall time for the evaluator to fill a P x Q matrix with E episodes per cell, and query latency.

    python3 benchmarks/evaluator.py --checkpoints 10 --episodes 64 --cells-per-round 100
    python3 benchmarks/evaluator.py --from-dir runs/fused_gpu/checkpoints ...   # trained policies
    python3 benchmarks/evaluator.py --record-every 1 ...   # recording overhead: compare with 0

Starts a real league_db service, registers `--checkpoints` per role (from a fused trainer's
per-role checkpoint files, spread over its run, or freshly initialised learners whose
near-zero actions stand still, so every episode lasts the full 1000 steps: the worst case),
then runs the evaluator's rounds in this process until every cell holds `--episodes` episodes.
Reports the compile time, the fill time (rounds, result writes, ratings), the env-steps/s of
the rounds, the outcome mix, and the median latency of standings and matrix queries through the
service.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.league_db.conftest import ServiceProcess  # noqa: E402


def checkpoint_blobs(args, role):
    """-> [(learner_step, env_steps, blob)] for one role, oldest first."""
    import flax.serialization
    import jax

    if args.from_dir:
        files = sorted(pathlib.Path(args.from_dir).glob(f"iter-*.{role}.ckpt"))
        if len(files) < args.checkpoints:
            raise SystemExit(f"{args.from_dir} holds {len(files)} {role} checkpoints, need {args.checkpoints}")
        picks = [files[round(k * (len(files) - 1) / max(1, args.checkpoints - 1))] for k in range(args.checkpoints)]
        out = []
        for f in picks:
            data = f.read_bytes()
            meta = json.loads(flax.serialization.msgpack_restore(data)["metadata"])
            out.append((int(meta["iteration"]), int(meta["env_steps"]), data))
        return out
    from services.common import checkpoint
    from services.learner import ppo
    from sim import make_env
    from sim.networks import PolicyNetworks

    env = make_env("flat", obs="privileged", num_envs=1)
    networks = PolicyNetworks(env.obs_size["actor"], env.obs_size["critic"], env.action_size)
    return [(k + 1, 0, checkpoint.to_bytes(ppo.init_learner(networks, ppo.PPOConfig(),
                                                            jax.random.PRNGKey(1000 * (role == "prey") + k)), {}))
            for k in range(args.checkpoints)]


def median_ms(fn, n=20):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoints", type=int, default=10, help="per role")
    parser.add_argument("--episodes", type=int, default=64, help="per cell")
    parser.add_argument("--cells-per-round", type=int, default=100)
    parser.add_argument("--from-dir", help="a fused run's checkpoint folder (iter-*.<role>.ckpt)")
    parser.add_argument("--sampled", action="store_true", help="sample actions instead of the mean")
    parser.add_argument("--record-every", type=int, default=0,
                        help="record a match every N rounds (0: recording off, no state buffers)")
    parser.add_argument("--json")
    args = parser.parse_args(argv)

    from services.common.league_client import LeagueClient
    from services.common.zenoh_session import ZenohConfig, open_session
    from services.evaluator.service import Evaluator, load_evaluator_file

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="pounce-evaluator-"))
    service = ServiceProcess(tmp, f"sqlite:///{tmp}/league.sqlite").start()
    try:
        session = open_session(ZenohConfig(connect=(service.endpoint,)))
        league = LeagueClient(session, "t", timeout_s=60)
        for role in ("predator", "prey"):
            parent = None
            for step, env_steps, blob in checkpoint_blobs(args, role):
                parent = league.register_checkpoint(role, step, env_steps, blob, parent)["id"]
        file = load_evaluator_file(None, {
            "run.name": "t", "zenoh.connect": [service.endpoint],
            "evaluator.cells_per_round": args.cells_per_round, "evaluator.episodes_per_cell": args.episodes,
            "evaluator.spread": args.checkpoints, "evaluator.state_dir": str(tmp / "evaluator"),
            "evaluator.deterministic": not args.sampled,
            "evaluator.record": args.record_every > 0, "evaluator.record_every": args.record_every,
            "evaluator.recordings_dir": str(tmp / "recordings"),
        })
        evaluator = Evaluator(file)
        evaluator.compile()
        evaluator.connect(league)
        t0 = time.monotonic()
        rounds = []
        cells = args.checkpoints ** 2
        while True:
            m = league.matrix(source="evaluation")
            if len(m["cells"]) == cells and min(c[-1] for c in m["cells"]) >= args.episodes:
                break
            rounds.append(evaluator.play_round(league))
            print(f"round {len(rounds)}: {rounds[-1]['seconds']:.1f} s, "
                  f"{rounds[-1]['env_steps_per_s']:.0f} env-steps/s", flush=True)
        fill_s = time.monotonic() - t0
        outcomes = dict.fromkeys(m["outcomes"], 0)
        for c in m["cells"]:
            for name, n in zip(m["outcomes"], c[2:7]):
                outcomes[name] += n
        result = {
            "checkpoints_per_role": args.checkpoints, "episodes_per_cell": args.episodes,
            "cells_per_round": args.cells_per_round, "envs_per_round": evaluator.env.num_envs,
            "record_every": args.record_every,
            "recordings": len(list((tmp / "recordings").glob("*.mcap"))),
            "policies": "fused run " + str(args.from_dir) if args.from_dir else "initialised (stand still)",
            "compile_s": evaluator.compile_s, "fill_s": fill_s, "rounds": len(rounds),
            "round_s": [r["seconds"] for r in rounds], "env_steps_per_s": [r["env_steps_per_s"] for r in rounds],
            "mean_episode_steps": [r["mean_episode_steps"] for r in rounds], "outcomes": outcomes,
            "nash_value": rounds[-1]["nash_value"] if rounds else None,
            "standings_ms": median_ms(league.standings), "matrix_ms": median_ms(league.matrix),
        }
        print(json.dumps(result, indent=1))
        if args.json:
            pathlib.Path(args.json).write_text(json.dumps(result, indent=1))
        session.close()
    finally:
        service.stop()


if __name__ == "__main__":
    main()
