"""The jitted rollout shared by the fused trainer, the actor pool and the evaluator.

`make_rollout(env, networks, horizon)` returns `rollout(params_by_role, env_state, key) ->
(env_state, Trajectory)`: `horizon` policy steps of both roles acting with their own policy
params, as one `lax.scan`. The trajectory keeps what PPO needs and nothing it can recompute
(values are recomputed by the learner with its own critic).
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from sim.env import PredatorPreyEnv, State
from sim.networks import VALUE_HEADS, PolicyNetworks
from sim.scene import ROLES


@flax.struct.dataclass
class RoleTrajectory:
    """One role's side of a rollout; arrays are [T, B, ...]."""

    actor_obs: jax.Array  # [T, B, n_actor] the observation the action was taken from
    critic_obs: jax.Array  # [T, B, n_critic]
    action: jax.Array  # [T, B, 12] unclipped Gaussian sample
    log_prob: jax.Array  # [T, B] behaviour log-probability of `action`
    reward: jax.Array  # [T, B, 3] per reward group, VALUE_HEADS order
    final_critic_obs: jax.Array  # [T, B, n_critic] the state a step reached, before any auto-reset
    bootstrap_critic_obs: jax.Array  # [B, n_critic] critic obs after the last step


@flax.struct.dataclass
class Trajectory:
    roles: dict[str, RoleTrajectory]
    terminated: jax.Array  # [T, B] float
    truncated: jax.Array  # [T, B] float
    outcome: jax.Array  # [T, B] int32 (Outcome code where an episode ended)
    metrics: dict[str, jax.Array]  # [T, B] each: planar speeds, distance


def make_rollout(env: PredatorPreyEnv, networks: PolicyNetworks, horizon: int, deterministic: bool = False):
    def rollout(params_by_role: dict[str, Any], env_state: State, key):
        def policy_step(state: State, step_key):
            keys = dict(zip(ROLES, jax.random.split(step_key, len(ROLES))))
            actions, log_probs = {}, {}
            for role in ROLES:
                actions[role], log_probs[role] = networks.act(
                    params_by_role[role], state.obs[role]["actor"], keys[role], deterministic
                )
            next_state = env.step(state, actions)
            per_role = {
                role: dict(
                    actor_obs=state.obs[role]["actor"],
                    critic_obs=state.obs[role]["critic"],
                    action=actions[role],
                    log_prob=log_probs[role],
                    reward=jnp.stack([next_state.reward[role][g] for g in VALUE_HEADS], -1),
                    final_critic_obs=next_state.info["final_critic_obs"][role],
                )
                for role in ROLES
            }
            step_out = dict(
                roles=per_role,
                terminated=next_state.info["terminated"],
                truncated=next_state.info["truncated"],
                outcome=next_state.outcome,
                metrics={
                    k: next_state.metrics[k]
                    for k in ("planar_speed/predator", "planar_speed/prey", "distance_m")
                },
            )
            return next_state, step_out

        env_state, out = jax.lax.scan(policy_step, env_state, jax.random.split(key, horizon))
        roles = {
            role: RoleTrajectory(**out["roles"][role], bootstrap_critic_obs=env_state.obs[role]["critic"])
            for role in ROLES
        }
        trajectory = Trajectory(
            roles=roles,
            terminated=out["terminated"],
            truncated=out["truncated"],
            outcome=out["outcome"],
            metrics=out["metrics"],
        )
        return env_state, trajectory

    return rollout
