"""PPO on stale data: a role's learner updated from rollouts acted with its params of `--lag`
updates before, as the league's learners are (issue 26). Prints each update's approx KL and clip
fraction, for the plain objective (clipped against the behaviour policy) or the decoupled one
(services/learner/ppo.py: clipped against the proximal policy, weighted by pi_prox / pi_behav).

    python3 benchmarks/lag_stability.py --predator RUN/learner_predator/step-N.ckpt \\
        --prey RUN/learner_prey/step-M.ckpt --lag 1 --objective decoupled --json out.jsonl

The learning role starts from its learner checkpoint (params and Adam state); the other role acts
with its checkpoint, frozen. The trajectories take the actor pool's path: compacted to float16,
the behaviour log-prob recomputed on them, rebuilt as the learner rebuilds them.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.cross_play import env_section_of  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--predator", required=True, help="the predator's learner checkpoint (step-*.ckpt)")
    parser.add_argument("--prey", required=True, help="the prey's learner checkpoint (step-*.ckpt)")
    parser.add_argument("--role", choices=("predator", "prey"), default="predator", help="the role that learns")
    parser.add_argument("--lag", type=int, default=1, help="behaviour params this many updates old (0: on-policy)")
    parser.add_argument("--objective", choices=("behaviour", "decoupled"), default="decoupled",
                        help="behaviour: clip against the behaviour policy (the objective before 2026-12-23)")
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--horizon", type=int, default=32)
    parser.add_argument("--updates", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="append one JSON line per update here")
    args = parser.parse_args(argv)
    if args.lag < 0 or args.num_envs < 1 or args.updates < 1:
        parser.error("--lag must be >= 0, --num-envs and --updates >= 1")

    import jax

    from services.common import checkpoint
    from services.learner import ppo
    from sim import compact
    from sim.networks import networks_for, policy_params
    from sim.rollout import make_rollout

    paths = {"predator": pathlib.Path(args.predator), "prey": pathlib.Path(args.prey)}
    env = env_section_of(checkpoint.metadata_of(paths["predator"]), None).make(args.num_envs)
    networks = networks_for(env)
    cfg = ppo.PPOConfig().for_role(args.role)
    template = ppo.init_learner(networks, cfg, jax.random.PRNGKey(0))
    states = {role: checkpoint.load(path, template)[0] for role, path in paths.items()}
    learner, other = states[args.role], ("prey" if args.role == "predator" else "predator")
    frozen = policy_params(states[other].params)
    layout = compact.Layout.of(env.config, args.role)
    rollout = jax.jit(make_rollout(env, networks, args.horizon))
    on_policy = args.objective == "behaviour"  # the plain objective, whatever the data's lag

    @jax.jit
    def travelled(traj, behaviour):  # the actor pool's compaction, then the learner's rebuild
        return compact.rebuild(layout, compact.for_learner(layout, traj.roles[args.role], traj.terminated,
                                                           traj.truncated, args.num_envs * args.horizon,
                                                           networks, behaviour))

    @jax.jit
    def learn(state, rebuilt, key):
        traj, terminated, truncated = rebuilt
        return ppo.update(state, networks, traj, terminated, truncated, key, cfg, on_policy=on_policy)

    key = jax.random.PRNGKey(args.seed)
    key, k_reset = jax.random.split(key)
    env_state = jax.jit(env.reset)(k_reset)
    history = [policy_params(learner.params)]
    out = open(args.json, "a") if args.json else None
    for update in range(args.updates):
        behaviour = history[max(0, len(history) - 1 - args.lag)]
        key, k_play, k_learn = jax.random.split(key, 3)
        env_state, traj = rollout({args.role: behaviour, other: frozen}, env_state, k_play)
        learner, metrics = learn(learner, travelled(traj, behaviour), k_learn)
        history = (history + [policy_params(learner.params)])[-(args.lag + 1):]
        m = {k: float(v) for k, v in jax.device_get(metrics).items()}
        row = {"role": args.role, "lag": args.lag, "objective": args.objective, "num_envs": args.num_envs,
               "update": update, "approx_kl": m["ppo/approx_kl"], "clip_fraction": m["ppo/clip_fraction"],
               "behaviour_kl": m.get("ppo/behaviour_kl", 0.0)}
        print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
        if out:
            out.write(json.dumps(row) + "\n")
            out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
