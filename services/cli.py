"""The `pounce` console script.

Parses the command line and hands each subcommand to the code that runs it, importing that code
only then: `pounce --help` and the light subcommands never load JAX.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parent.parent
# Arguments that name files: made absolute against the caller's directory before the command
# moves to the profile's repository (see `_run_from_repository`).
PATH_ARGS = ("config", "checkpoint", "out", "run_dir", "ready_file", "blob_dir", "match")


def _sim_info(args) -> int:
    from sim import make_env, observations
    from sim.scene import ROLES

    env = make_env(args.terrain, obs=args.obs, num_envs=1)
    m = env.mj_model
    facts = {
        "terrain": args.terrain,
        "obs": args.obs,
        "physics_dt_s": float(m.opt.timestep),
        "policy_dt_s": env.ctrl_dt_s,
        "nq": int(m.nq),
        "nv": int(m.nv),
        "actuators_per_robot": len(env.ids.predator.actuators),
        "robot_mass_kg": {r: float(m.body_subtreemass[env.ids.robot(r).trunk_body]) for r in ROLES},
        "obs_size": env.obs_size,
        "action_size": env.action_size,
    }
    if args.json:
        print(json.dumps(facts, indent=1))
    else:
        for k, v in facts.items():
            print(f"{k:20s} {v}")
        print()
        print(observations.describe(env.config.observation, args.obs))
    return 0


def _sim_rollout(args) -> int:
    import jax
    import jax.numpy as jnp

    from sim import Outcome, make_env

    env = make_env(args.terrain, obs=args.obs, num_envs=args.num_envs)
    key = jax.random.PRNGKey(args.seed)
    state = env.reset(key)
    counts = {o.name: 0 for o in Outcome if o != Outcome.NONE}
    shape = (args.num_envs, env.action_size)
    start = time.perf_counter()
    for t in range(args.steps):
        key, k1, k2 = jax.random.split(key, 3)
        actions = {
            "predator": args.action_std * jax.random.normal(k1, shape),
            "prey": args.action_std * jax.random.normal(k2, shape),
        }
        state = env.step(state, actions)
        ended = jnp.asarray(state.outcome)[jnp.asarray(state.done) > 0]
        for code in ended.tolist():
            counts[Outcome(code).name] += 1
        if (t + 1) % max(1, args.steps // 20) == 0 or t + 1 == args.steps:
            elapsed = time.perf_counter() - start
            print(
                f"\rstep {t + 1}/{args.steps}  {(t + 1) * args.num_envs / elapsed:8.0f} env-steps/s  "
                + "  ".join(f"{k}={v}" for k, v in counts.items()),
                end="", file=sys.stderr, flush=True,
            )
    print(file=sys.stderr)
    print(json.dumps({"steps": args.steps, "num_envs": args.num_envs, "outcomes": counts}))
    return 0


def _train_fused(args) -> int:
    from services.learner import fused

    return fused.main(args)


def _export(args) -> int:
    from services.learner import export

    return export.main(args)


def _service_league_db(args) -> int:
    from services.league_db import service

    return service.main(args)


def _league(args) -> int:
    from services.league_db import cli

    return cli.main(args)


def _service_learner(args) -> int:
    from services.learner import service

    return service.main(args)


def _service_actor_pool(args) -> int:
    from services.actor_pool import service

    return service.main(args)


def _service_actor_worker(args) -> int:
    from services.actor_pool import service

    return service.worker_main(args)


def _service_evaluator(args) -> int:
    from services.evaluator import service

    return service.main(args)


def _dashboard(args) -> int:
    from services.dashboard import app

    return app.main(args)


def _replay(args) -> int:
    from services.dashboard import app

    return app.replay_main(args)


DEFAULT_PROFILE = "deploy/profiles/local.toml"


def _version() -> str:
    """The installed package's version and the game's base version (results carry the latter,
    with a hash of the [env] settings)."""
    from importlib import metadata

    from sim import SIM_VERSION

    try:
        version = metadata.version("pounce")
    except metadata.PackageNotFoundError:  # run from a checkout without `pip install -e`
        version = "unknown (not installed)"
    return f"pounce {version} (game {SIM_VERSION})"


def _config_args(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """--config PROFILE and --set SECTION.KEY=VALUE, the same pair on every command that reads a profile."""
    parser.add_argument("--config", default=default,
                        help=f"profile TOML (default: {default})" if default else "profile TOML")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one profile key after the file, validated like it, "
                             "e.g. --set env.reward.prey.survival=100 (repeatable)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pounce", description="predator-prey self-play for two Go2s")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True)
    for add in (_add_sim, _add_training, _add_services, _add_viewing, _add_deploy, _add_league):
        add(sub)
    return parser


def _add_sim(sub) -> None:
    sim = sub.add_parser("sim", help="the game itself: model facts, quick rollouts")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True)
    for name, fn, doc in (
        ("info", _sim_info, "model facts and the observation layout"),
        ("rollout", _sim_rollout, "a random-action rollout with outcome counts (a smoke test)"),
    ):
        p = sim_sub.add_parser(name, help=doc)
        p.add_argument("--terrain", default="flat")
        p.add_argument("--obs", default="privileged")
        p.set_defaults(handler=fn)
        if name == "info":
            p.add_argument("--json", action="store_true")
        else:
            p.add_argument("--num-envs", type=int, default=16)
            p.add_argument("--steps", type=int, default=200)
            p.add_argument("--seed", type=int, default=0)
            p.add_argument("--action-std", type=float, default=0.5)


def _add_training(sub) -> None:
    """train-fused, and export of what it (or a learner) wrote."""
    fused = sub.add_parser("train-fused", help="fused single-process self-play PPO (both roles)")
    _config_args(fused)
    fused.add_argument("--num-envs", type=int)
    fused.add_argument("--iterations", type=int)
    fused.add_argument("--horizon", type=int)
    fused.add_argument("--seed", type=int)
    fused.add_argument("--checkpoint-every", type=int)
    fused.add_argument("--run-dir")
    fused.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in run_dir")
    fused.add_argument("--no-progress", action="store_true", help="no live progress line")
    fused.set_defaults(handler=_train_fused)

    exp = sub.add_parser("export", help="a checkpoint's policy as ONNX, with a JSON sidecar of its contract")
    exp.add_argument("checkpoint", help="one role's checkpoint file (fused iter-*.ROLE.ckpt, learner step-*.ckpt, "
                                        "or a league blob)")
    exp.add_argument("--format", default="onnx", help="onnx (the only one for now)")
    exp.add_argument("--out", help="folder for NAME.onnx and NAME.json (default: beside the checkpoint)")
    exp.add_argument("--config", help="take [env] from this profile instead of the checkpoint's metadata")
    exp.set_defaults(handler=_export)


def _add_services(sub) -> None:
    """`pounce service NAME`: one process of the league (deploy/up starts them)."""
    service = sub.add_parser("service", help="run one service process")
    service_sub = service.add_subparsers(dest="service_command", required=True)
    ldb = service_sub.add_parser("league-db", help="the league store and Zenoh hub (router)")
    _config_args(ldb, DEFAULT_PROFILE)
    ldb.add_argument("--db-url")
    ldb.add_argument("--blob-dir")
    ldb.add_argument("--endpoint")
    ldb.add_argument("--ready-file", help="written once the service answers queries")
    ldb.set_defaults(handler=_service_league_db)
    learner = service_sub.add_parser("learner", help="PPO learner for one role")
    learner.add_argument("--role", required=True, choices=("predator", "prey"))
    _config_args(learner, DEFAULT_PROFILE)
    learner.add_argument("--run")
    learner.set_defaults(handler=_service_learner)
    pool = service_sub.add_parser("actor-pool", help="rollout workers streaming trajectories")
    _config_args(pool, DEFAULT_PROFILE)
    pool.add_argument("--run")
    pool.add_argument("--workers", type=int)
    pool.set_defaults(handler=_service_actor_pool)
    worker = service_sub.add_parser("actor-worker", help="one actor-pool worker (started by the pool)")
    _config_args(worker, DEFAULT_PROFILE)
    worker.add_argument("--run")
    worker.add_argument("--index", type=int, default=0)
    worker.set_defaults(handler=_service_actor_worker)
    evaluator = service_sub.add_parser("evaluator", help="fills the win-rate matrix, rates, matchmakes")
    _config_args(evaluator, DEFAULT_PROFILE)
    evaluator.add_argument("--run")
    evaluator.add_argument("--rounds", type=int, help="stop after this many rounds (default: run until stopped)")
    evaluator.set_defaults(handler=_service_evaluator)


def _add_viewing(sub) -> None:
    dash = sub.add_parser("dashboard", help="the Rerun dashboard (server + web viewer on 127.0.0.1)")
    _config_args(dash, DEFAULT_PROFILE)
    dash.add_argument("--run")
    dash.add_argument("--grpc-port", type=int)
    dash.add_argument("--web-port", type=int)
    dash.set_defaults(handler=_dashboard)
    rep = sub.add_parser("replay", help="a recorded match in the dashboard, or into an .rrd file")
    rep.add_argument("match", help="an evaluation result id or an .mcap file")
    rep.add_argument("--out", help="write this .rrd file instead of sending to the dashboard")
    _config_args(rep, DEFAULT_PROFILE)
    rep.add_argument("--run")
    rep.set_defaults(handler=_replay)


def _add_deploy(sub) -> None:
    for name, doc in (("up", "start a whole run from a profile (deploy/up)"),
                      ("status", "a run's services and health; exits 0 only when healthy (deploy/status)"),
                      ("down", "stop a run (deploy/down)"),
                      ("scale", "grow or shrink a Ray-engine run's actor pool (deploy/scale)")):
        sub.add_parser(name, help=doc, add_help=False)  # `main` hands these to deploy.supervisor as they are


def _add_league(sub) -> None:
    league = sub.add_parser("league", help="league standings, matrix, checkpoints, matches")
    league_sub = league.add_subparsers(dest="league_command", required=True)
    for name, doc in (
        ("standings", "per-checkpoint rating, games and win rate"),
        ("matrix", "the predator x prey win-rate matrix"),
        ("checkpoints", "registered checkpoints"),
        ("matches", "the latest results"),
    ):
        p = league_sub.add_parser(name, help=doc)
        _config_args(p, DEFAULT_PROFILE)
        p.add_argument("--run")
        p.add_argument("--json", action="store_true")
        if name in ("standings", "checkpoints"):
            p.add_argument("--role", choices=("predator", "prey"))
        if name in ("standings", "matrix", "matches"):
            p.add_argument("--source", choices=("training", "evaluation"))
        if name == "matches":
            p.add_argument("--limit", type=int, default=50)
        p.set_defaults(handler=_league)


def _exit_with_parent():
    """A supervised process (POUNCE_PARENT_PID set by its supervisor) stops cleanly, SIGTERM to
    itself, when that parent dies, even by SIGKILL: no orphan keeps publishing or holding files."""
    import os
    import signal
    import threading

    parent = os.environ.get("POUNCE_PARENT_PID")
    if not parent:
        return

    def watch():
        while os.getppid() == int(parent):
            time.sleep(0.5)
        print(f"pounce: parent {parent} is gone; stopping", file=sys.stderr)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30)
        os._exit(1)  # a clean stop that hangs must not outlive its parent

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def _repository_of(profile: pathlib.Path | None) -> pathlib.Path:
    """The checkout a profile belongs to (the nearest folder above it with deploy/profiles/);
    this one for a profile kept elsewhere, or none."""
    if profile is not None:
        for folder in profile.resolve().parents:
            if (folder / "deploy" / "profiles").is_dir() and (folder / "services").is_dir():
                return folder
    return REPO


def _callers(value: str, must_exist: bool) -> str | None:
    """A path the caller gave, relative to where they stand, made absolute (the command then
    runs elsewhere); None when `must_exist` and no such file is there (not a path of theirs)."""
    mine = pathlib.Path.cwd() / value
    return None if must_exist and not mine.is_file() else str(mine)


def _run_from_repository(args) -> None:
    """Commands work from any directory: the caller's relative paths become absolute, then the
    command runs in the profile's repository, where the profile's own relative paths
    (runs/{run}, the league database, recordings) point."""
    for name in PATH_ARGS:
        value = getattr(args, name, None)
        if not isinstance(value, str) or not value:
            continue
        # the default profile is the repository's own unless the caller has one; a match
        # that is no file is a result id
        mine = _callers(value, must_exist=(name == "config" and value == DEFAULT_PROFILE) or name == "match")
        if mine is not None:
            setattr(args, name, mine)
    config = getattr(args, "config", None)
    os.chdir(_repository_of(pathlib.Path(config) if config else None))


DEPLOY_COMMANDS = ("up", "status", "down", "scale")


def _deploy(argv: list[str]) -> int:
    """`pounce up|status|down|scale ...`: deploy/supervisor.py's own command line, run from the
    repository (a --profile file named relative to the caller is made absolute first)."""
    argv = list(argv)
    for i, arg in enumerate(argv[:-1]):
        if arg == "--profile":  # a named profile (local, gpu) is no file of the caller's
            argv[i + 1] = _callers(argv[i + 1], must_exist=True) or argv[i + 1]
    os.chdir(REPO)
    from deploy import supervisor

    return supervisor.main(argv)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in DEPLOY_COMMANDS:
        return _deploy(argv)
    args = build_parser().parse_args(argv)
    _run_from_repository(args)
    if args.command in ("service", "dashboard"):
        _exit_with_parent()
    try:
        return args.handler(args)
    except (ValueError, RuntimeError) as err:  # bad input, bad checkpoint: a message, not a traceback
        print(f"pounce: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
