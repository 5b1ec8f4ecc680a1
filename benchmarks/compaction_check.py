"""Does the learner see what the actor acted on? Rollouts with two checkpoints' params through the
actor pool's path (float16 compaction, the behaviour log-prob recomputed), then the learner's
rebuild: prints, per rollout and role, how far the rebuilt actor and critic observations are from
the ones acted on, and the recomputed behaviour log-prob from the sampled one (issue 26).

    python3 benchmarks/compaction_check.py --predator RUN/learner_predator/step-N.ckpt \\
        --prey RUN/learner_prey/step-M.ckpt [--num-envs 128] [--rollouts 6]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.cross_play import env_section_of  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--predator", required=True, help="any predator checkpoint")
    parser.add_argument("--prey", required=True, help="any prey checkpoint")
    parser.add_argument("--num-envs", type=int, default=128)
    parser.add_argument("--horizon", type=int, default=32)
    parser.add_argument("--rollouts", type=int, default=6)
    args = parser.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import numpy as np

    from services.common import checkpoint
    from sim import compact
    from sim.networks import networks_for, policy_params
    from sim.rollout import make_rollout
    from sim.scene import ROLES

    paths = {"predator": pathlib.Path(args.predator), "prey": pathlib.Path(args.prey)}
    env = env_section_of(checkpoint.metadata_of(paths["predator"]), None).make(args.num_envs)
    networks = networks_for(env)
    template = policy_params(networks.init(jax.random.PRNGKey(0)))
    params = {r: checkpoint.policy_params_from_blob(template, p.read_bytes()) for r, p in paths.items()}
    layouts = {r: compact.Layout.of(env.config, r) for r in ROLES}
    rollout = jax.jit(make_rollout(env, networks, args.horizon))

    @jax.jit
    def errors(traj):
        out = {}
        for role in ROLES:
            acted = traj.roles[role]
            c = compact.for_learner(layouts[role], acted, traj.terminated, traj.truncated, args.num_envs * args.horizon,
                                    networks, params[role])
            rebuilt, _, _ = compact.rebuild(layouts[role], c)
            out[role] = {"actor_obs": jnp.abs(rebuilt.actor_obs - acted.actor_obs).max(-1),
                         "critic_obs": jnp.abs(rebuilt.critic_obs - acted.critic_obs).max(-1),
                         "log_prob": jnp.abs(c.log_prob - acted.log_prob)}
        return out

    key = jax.random.PRNGKey(0)
    key, k_reset = jax.random.split(key)
    state = jax.jit(env.reset)(k_reset)
    for r in range(args.rollouts):
        key, k = jax.random.split(key)
        state, traj = rollout(params, state, k)
        for role, e in jax.device_get(errors(traj)).items():
            print(f"rollout {r} {role}: |actor obs| max {e['actor_obs'].max():.4f}, |critic obs| max "
                  f"{e['critic_obs'].max():.4f}, |log-prob| mean {e['log_prob'].mean():.4f} "
                  f"p99 {np.quantile(e['log_prob'], 0.99):.4f} max {e['log_prob'].max():.4f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
