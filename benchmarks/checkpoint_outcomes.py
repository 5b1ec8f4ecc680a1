"""How a fused run's latest checkpoint pair plays: one whole episode per lane from a fresh reset.

    python3 benchmarks/checkpoint_outcomes.py runs/fused_gpu_full_vision --num-envs 64 --rounds 4 [--iteration N]

The trainer's logged failure rate is over the episodes that ended in one logged rollout. Right
after a (re)start no lane can have timed out yet (an episode is 1000 steps, a rollout 32), so
those rollouts count only the short episodes, mostly falls, and the rate reads high; later the
lanes that timed out together end together, and one logged rollout may or may not hold that
burst. Here every lane plays exactly one episode to its end, so the rates are over whole
episodes. Actions are sampled as in training (--deterministic for the mean action), the terrain
is the checkpoint's curriculum level cap (or --level), the config is the checkpoint's own.
Prints the outcome counts, the rates with their binomial standard errors and 95% Wilson
intervals, and each role's mean planar speed over the episodes; --json keeps them.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def wilson_interval(hits: int, total: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95% Wilson score interval of a binomial rate (sound near 0 and 1, unlike p +- 2 SE)."""
    if not total:
        return float("nan"), float("nan")
    p = hits / total
    centre = (p + z * z / (2 * total)) / (1 + z * z / total)
    half = z * math.sqrt(p * (1 - p) / total + z * z / (4 * total * total)) / (1 + z * z / total)
    return max(0.0, centre - half), min(1.0, centre + half)


def rate(hits: int, total: int) -> dict:
    p = hits / total if total else float("nan")
    return {"rate": p, "stderr": math.sqrt(p * (1 - p) / total) if total else float("nan"), "n": total,
            "hits": hits, "ci95": list(wilson_interval(hits, total))}


def outcome_rates(counts: dict[str, int]) -> dict:
    """Outcome counts by name -> the locomotion failure rate (of every episode) and the prey's win
    rate (of the decided ones), each with its interval."""
    from sim.outcome import DECIDED, FALLS, PREY_WINS

    count = lambda outcomes: sum(counts[o.name.lower()] for o in outcomes)  # noqa: E731
    return {"locomotion_failure": rate(count(FALLS), sum(counts.values())),
            "prey_win": rate(count(PREY_WINS), count(DECIDED))}


def play_whole_episodes(env, networks, params_by_role, rounds: int, seed: int, deterministic: bool,
                        level: int = 0, first_lane: dict | None = None) -> dict:
    """`rounds` fresh resets of `env` (one episode per lane each, from step 0) with one policy per
    role -> outcome counts, rates with intervals, mean length and each role's mean planar speed.
    `first_lane`, a dict, gets the first round's first episode for a match recording (as the
    evaluator records one): its qpos and scalars per step, outcome code, length and layout."""
    import jax
    import numpy as np

    from sim.outcome import Outcome
    from sim.rollout import make_match_runner
    from sim.scene import ROLES

    # The match runner plays `groups` param sets side by side (leading axis); here one pair. An
    # untrained checkpoint keeps a Python float leaf (the normalizers' std_eps): asarray first.
    params = {role: jax.tree_util.tree_map(lambda x: np.asarray(x)[None], params_by_role[role]) for role in ROLES}
    run = jax.jit(make_match_runner(env, networks, groups=1, deterministic=deterministic,
                                    record_lanes=int(first_lane is not None)))
    counts = {o.name.lower(): 0 for o in Outcome if o != Outcome.NONE}
    unfinished, lengths, speed_sums = 0, [], np.zeros(len(ROLES))
    key = jax.random.PRNGKey(seed)
    start = time.perf_counter()
    for r in range(rounds):
        key, k_reset, k_run = jax.random.split(key, 3)
        state = env.reset(k_reset, level_cap=level, random_start=False)
        _, res = run(params, state, k_run)
        res = jax.device_get(res)
        if first_lane is not None and r == 0:
            length = int(res.length[0])
            first_lane.update(qpos=np.asarray(res.qpos[:length, 0]), scalars=np.asarray(res.scalars[:length, 0]),
                              outcome=int(res.outcome[0]), length=length,
                              layout=jax.tree_util.tree_map(lambda x: np.asarray(x[0]),
                                                            jax.device_get(state.info["layout"])))
        finished = np.asarray(res.finished)
        unfinished += int((~finished).sum())
        for o in Outcome:
            if o != Outcome.NONE:
                counts[o.name.lower()] += int(((np.asarray(res.outcome) == o) & finished).sum())
        lengths.extend(np.asarray(res.length)[finished].tolist())
        speed_sums += np.asarray(res.planar_speed_sum)[finished].sum(0)
        print(f"round {r + 1}/{rounds}: {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)
    return {
        "episodes": sum(counts.values()), "unfinished": unfinished, "counts": counts,
        "mean_length_steps": float(np.mean(lengths)) if lengths else float("nan"),
        **outcome_rates(counts),
        # Per-step means over every step of the finished episodes.
        "planar_speed_mps": {role: float(speed_sums[i] / max(sum(lengths), 1)) for i, role in enumerate(ROLES)},
        "seconds": time.perf_counter() - start,
    }


def report(name: str, result: dict) -> None:
    print(f"{name}: {result['episodes']} episodes ({result['unfinished']} unfinished), "
          f"mean length {result['mean_length_steps']:.0f} steps")
    print("  outcomes: " + ", ".join(f"{k} {v}" for k, v in result["counts"].items()))
    for key in ("locomotion_failure", "prey_win"):
        r = result[key]
        print(f"  {key}: {r['rate']:.3f} ± {r['stderr']:.3f} (of {r['n']}; 95% {r['ci95'][0]:.3f}-{r['ci95'][1]:.3f})")
    print("  mean planar speed: " + ", ".join(f"{k} {v:.2f} m/s" for k, v in result["planar_speed_mps"].items()))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--num-envs", type=int, default=64, help="lanes per round")
    parser.add_argument("--rounds", type=int, default=1, help="fresh resets, one episode per lane each")
    parser.add_argument("--level", type=int, default=None, help="terrain level cap (default: the checkpoint's)")
    parser.add_argument("--iteration", type=int, default=None, help="this iteration's checkpoint pair (default: the latest)")
    parser.add_argument("--deterministic", action="store_true", help="the policies' mean actions")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.num_envs < 1 or args.rounds < 1:
        parser.error("--num-envs and --rounds must be at least 1")

    import jax

    from services.common import checkpoint
    from services.common import config as config_lib
    from services.learner.fused import FusedConfig, FusedTrainer
    from sim.networks import policy_params
    from sim.scene import ROLES

    run_dir = pathlib.Path(args.run_dir)
    if args.iteration is None:
        last = checkpoint.latest(run_dir / "checkpoints", "iter-*.prey.ckpt")
    else:
        last = run_dir / "checkpoints" / f"iter-{args.iteration:08d}.prey.ckpt"
        last = last if last.is_file() else None
    if last is None:
        raise SystemExit(f"no checkpoint pair{'' if args.iteration is None else f' of iteration {args.iteration}'} "
                         f"in {run_dir / 'checkpoints'}")
    metadata = checkpoint.metadata_of(last)
    mapping = metadata["config"]
    mapping["train"] = dict(mapping["train"], num_envs=args.num_envs, run_dir=str(run_dir))
    # Nothing trains here: the profile's estimator train_fraction (0.25 on the GPU) would ask for
    # lanes in multiples of 16; at 1.0 only multiples of the estimator's minibatches (4).
    mapping["estimator"] = dict(mapping.get("estimator", {}), train_fraction=1.0)
    try:
        cfg = config_lib.from_mapping(FusedConfig, mapping)
        trainer = FusedTrainer(cfg)
        learners, metadata = trainer.restore(jax.random.PRNGKey(0), args.iteration)
    except (config_lib.ConfigError, checkpoint.CheckpointError) as err:
        raise SystemExit(f"{last}: {err}") from None
    levels = trainer.env.terrain.num_levels
    if args.level is not None and not 0 <= args.level < levels:
        parser.error(f"--level {args.level}: this terrain has levels 0 .. {levels - 1}")
    level = args.level if args.level is not None else int(metadata.get("curriculum", {}).get("level", 0))
    params = {role: policy_params(learners[role].params) for role in ROLES}
    played = play_whole_episodes(trainer.env, trainer.networks, params, args.rounds, args.seed,
                                 args.deterministic, level)
    result = {"checkpoint": last.name, "iteration": metadata["iteration"], "obs": cfg.env.obs,
              "terrain": cfg.env.terrain, "level_cap": level, "deterministic": args.deterministic, **played}
    report(f"{last.name} ({cfg.env.obs} on {cfg.env.terrain}, level cap {level})", result)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
