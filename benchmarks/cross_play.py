"""Cross-play: one run's predator against another run's prey, whole episodes from fresh resets
(issue 26: the league's final predator against the same-era baseline's final prey, and the
reverse).

    python3 benchmarks/cross_play.py --predator runs/gpu/learner_predator/step-0000002800.ckpt \\
        --prey .gpu_runs/fused/checkpoints/iter-00001000.prey.ckpt --num-envs 1024 --json cross.json

A checkpoint is any file the project writes for one role: a learner's `step-*.ckpt`, a fused
trainer's `iter-*.<role>.ckpt`, or a league blob. The game (`[env]`) comes from the predator's
checkpoint metadata (a fused checkpoint's config, a learner's `env`), or from --config; the two
checkpoints must carry the same `sim_version` (the game's settings), unless --allow-other-games.
`--set env.KEY=VALUE` (repeatable) changes one thing of that game, e.g. a longer episode.
Writes the outcome counts and rates with 95% Wilson intervals (checkpoint_outcomes.py's format,
plus both checkpoints' names and games). --record FILE.mcap also writes the first episode as a
replayable match, as the evaluator records one (`pounce replay FILE.mcap`, or Foxglove).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.checkpoint_outcomes import play_whole_episodes, report  # noqa: E402
from services.common import config as config_lib  # noqa: E402


@dataclasses.dataclass(frozen=True)
class EnvFile:
    env: config_lib.EnvSection = config_lib.EnvSection()


def env_section_of(metadata: dict, config: str | None, overrides: list[str] | None = None):
    """The [env] a checkpoint was trained in (or the profile's, with --config), with each
    `--set env.KEY=VALUE` of `overrides` on top: the same game with one thing changed."""
    if config is not None:
        section = config_lib.load_sections(EnvFile, config).env
    else:
        try:
            section = config_lib.EnvSection.of_checkpoint(metadata)
        except config_lib.ConfigError as err:
            raise SystemExit(f"the predator's checkpoint: {err}; pass --config PROFILE") from None
    if not overrides:
        return section
    try:
        dotted = config_lib.parse_set(overrides)
        outside = [k for k in dotted if not k.startswith("env.")]
        if outside:
            raise config_lib.ConfigError(f"only env.* keys change the game here, not {outside}")
        mapping = config_lib.apply_overrides({"env": config_lib.to_mapping(section)}, dotted)
        return config_lib.from_mapping(EnvFile, mapping, where="--set").env
    except config_lib.ConfigError as err:
        raise SystemExit(f"--set: {err}") from None


def add_set_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", action="append", default=[], metavar="env.KEY=VALUE",
                        help="change one thing of the game the pair plays (repeatable), "
                             "e.g. env.reward.head_first_gates=gain")


def add_pair_arguments(parser: argparse.ArgumentParser, what: str, num_envs: int, steps: int) -> None:
    """The arguments of a script that rolls checkpoint pairs out from fresh resets: --pair
    (repeatable), --num-envs, --steps, --seed, --config, --json."""
    parser.add_argument("--pair", nargs=2, action="append", required=True, metavar=("PREDATOR", "PREY"),
                        help=f"a predator's and a prey's {what}; repeat for more pairs")
    parser.add_argument("--num-envs", type=int, default=num_envs)
    parser.add_argument("--steps", type=int, default=steps, help="policy steps per pair (an episode is 1000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--config", help="take [env] from this profile instead of the first predator's checkpoint")
    parser.add_argument("--json")


def check_pair_arguments(parser: argparse.ArgumentParser, args) -> None:
    if args.num_envs < 1 or args.steps < 1:
        parser.error("--num-envs and --steps must be at least 1")
    for pair in args.pair:
        for path in pair:
            if not pathlib.Path(path).is_file():
                parser.error(f"{path}: no such file")


def pairs_game(pairs: list[list[str]], config: str | None):
    """Checkpoint pairs that are to play in one env -> ({path: metadata}, the [env] section): every
    checkpoint must come from the first predator's game (its `sim_version`), and that game's
    [env] is the first predator's (or --config's). Raises SystemExit naming the odd one out."""
    from services.common import checkpoint

    metadata = {path: checkpoint.metadata_of(path) for pair in pairs for path in pair}
    first = metadata[pairs[0][0]]
    for path, meta in metadata.items():
        version = meta.get("sim_version")
        if None not in (version, first.get("sim_version")) and version != first["sim_version"]:
            raise SystemExit(f"{path} comes from another game ({version}) than {pairs[0][0]} ({first['sim_version']})")
    return metadata, env_section_of(first, config)


def role_params(paths: dict[str, str], metadata: dict, template, what: str = ""):
    """{role: checkpoint path} -> {role: params shaped like `template`}, each file checked to hold
    that role. `what` is added to a file's load error (e.g. why a league blob will not do)."""
    from services.common import checkpoint

    params = {}
    for role, path in paths.items():
        if metadata[path].get("role", role) != role:
            raise SystemExit(f"{path} is a {metadata[path]['role']} checkpoint, given as the {role}")
        try:
            params[role] = checkpoint.policy_params_from_blob(template, pathlib.Path(path).read_bytes())
        except checkpoint.CheckpointError as err:
            raise SystemExit(f"{path}: {err}{what}") from None
    return params


def pair_paths(parser: argparse.ArgumentParser, args) -> dict[str, pathlib.Path]:
    """--predator and --prey as paths, each an existing file (else the parser's error)."""
    paths = {"predator": pathlib.Path(args.predator), "prey": pathlib.Path(args.prey)}
    for role, path in paths.items():
        if not path.is_file():
            parser.error(f"--{role} {path}: no such file")
    return paths


def load_pair(paths: dict[str, pathlib.Path], config: str | None, num_envs: int, allow_other_games: bool = False,
              overrides: list[str] | None = None):
    """{"predator": path, "prey": path} -> (env of `num_envs` lanes in the predator's game, with
    `overrides` (`env.KEY=VALUE`) on top, its networks, {role: policy params}, {role: sim_version},
    the [env] section). Each file must be a checkpoint of its role; the two must come from one
    game unless `allow_other_games`. Raises SystemExit naming the file that will not do."""
    import jax

    from services.common import checkpoint
    from sim.networks import networks_for, policy_params

    metadata = {}
    for role, path in paths.items():
        try:
            metadata[role] = checkpoint.metadata_of(path)
        except Exception as err:  # noqa: BLE001  any unreadable file: say which
            raise SystemExit(f"--{role} {path}: not a checkpoint ({err})") from None
        if metadata[role].get("role", role) != role:
            raise SystemExit(f"--{role} {path} is a {metadata[role]['role']} checkpoint")
    versions = {role: m.get("sim_version") for role, m in metadata.items()}
    if None not in versions.values() and len(set(versions.values())) > 1 and not allow_other_games:
        raise SystemExit(f"the checkpoints come from different games: {versions} (--allow-other-games plays anyway)")
    section = env_section_of(metadata["predator"], config, overrides)
    env = section.make(num_envs)
    networks = networks_for(env)
    template = policy_params(networks.init(jax.random.PRNGKey(0)))
    params = {}
    for role, path in paths.items():
        try:
            params[role] = checkpoint.policy_params_from_blob(template, pathlib.Path(path).read_bytes())
        except checkpoint.CheckpointError as err:
            raise SystemExit(f"--{role} {path}: {err}") from None
    return env, networks, params, versions, section


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--predator", required=True, help="the predator's checkpoint file")
    parser.add_argument("--prey", required=True, help="the prey's checkpoint file")
    parser.add_argument("--config", help="take [env] from this profile instead of the predator's checkpoint")
    parser.add_argument("--num-envs", type=int, default=1024, help="lanes per round (one episode each)")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--deterministic", action="store_true", help="the policies' mean actions")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--allow-other-games", action="store_true",
                        help="play even when the checkpoints' sim_version differ")
    add_set_argument(parser)
    parser.add_argument("--json")
    parser.add_argument("--record", metavar="FILE.mcap", help="the first episode as a replayable MCAP match")
    args = parser.parse_args(argv)
    if args.num_envs < 1 or args.rounds < 1:
        parser.error("--num-envs and --rounds must be at least 1")
    paths = pair_paths(parser, args)

    env, networks, params, versions, section = load_pair(paths, args.config, args.num_envs,
                                                         args.allow_other_games, args.set)
    first = {} if args.record else None
    played = play_whole_episodes(env, networks, params, args.rounds, args.seed, args.deterministic,
                                 first_lane=first)
    result = {"predator": str(paths["predator"]), "prey": str(paths["prey"]), "sim_version": versions,
              "game": env.config.sim_version, "deterministic": args.deterministic, **played}
    report(f"{paths['predator'].name} vs {paths['prey'].name}", result)
    if args.record:
        from services.common import recording
        from sim.outcome import NAMES

        result["recording"] = str(recording.write_match(
            args.record, env.mj_model, first["qpos"], first["scalars"], env.ctrl_dt_s,
            {"run": "cross-play", "result_id": f"cross-play:{args.seed}:0", "predator_ckpt": paths["predator"].name,
             "prey_ckpt": paths["prey"].name, "seeds": [args.seed, 0], "sim_version": env.config.sim_version,
             "outcome": NAMES.get(first["outcome"], "none"), "episode_steps": first["length"],
             "deterministic": args.deterministic, "terrain": section.terrain, "obs": section.obs,
             "terrain_layout": recording.layout_json(first["layout"])}))
        print(f"  recorded the first episode ({NAMES.get(first['outcome'], 'none')}, {first['length']} steps): "
              f"{args.record}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
