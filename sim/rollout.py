"""The jitted rollout shared by the fused trainer, the actor pool and the evaluator.

`make_rollout(env, networks, horizon)` returns `rollout(params_by_role, env_state, key) ->
(env_state, Trajectory)`: `horizon` policy steps of both roles acting with their own policy
params, as one `lax.scan`. The trajectory keeps what PPO needs and nothing it can recompute
(values are recomputed by the learner with its own critic).

`make_match_runner(env, networks, groups)` is the evaluator's use of the same acting code: the
batch is `groups` equal blocks of lanes, block g playing predator params g against prey params g
(leaves with a leading [groups] axis), and every lane plays exactly one episode to its end
(batch-synchronous: a lane whose episode ended keeps stepping but is no longer counted, so
quick pairs are not over-sampled).
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

from sim.env import PredatorPreyEnv, State
from sim.networks import VALUE_HEADS, PolicyNetworks
from sim.scene import ROLES

# Env metrics a trajectory keeps as per-step means over its envs ([T] each): every weighted
# reward term (`reward/<role>/<group>/<term>`, the non-negative clip's correction) and
# `collided/<role>`.
SUMMED_METRICS = ("reward/", "collided/")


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
    metrics: dict[str, jax.Array]  # [T, B] each: planar speeds, distance; [T] for SUMMED_METRICS
    # Vision variants: per role lidar [T, B, K], visible [T, B], target [T, B, 6] and the
    # estimator memory at the window's start, memory0 [B, G]; None for privileged.
    vision: dict[str, dict[str, jax.Array]] | None = None


def act(networks: PolicyNetworks, params_by_role: dict[str, Any], state: State, key, deterministic: bool,
        groups: int | None = None):
    """Both roles' (actions, log_probs, actor inputs, state) for one policy step; the returned
    state carries the estimator's new memory (the env zeroes it where an episode ends). With
    `groups`, params leaves carry a leading [groups] axis and lane block g (of B / groups
    contiguous lanes) acts with params g."""
    keys = dict(zip(ROLES, jax.random.split(key, len(ROLES))))
    actions, log_probs, inputs, memory = {}, {}, {}, {}

    def one(params, obs, mem, k):
        x, new_mem = networks.actor_input(params, obs, mem)
        a, lp = networks.act(params, x, k, deterministic)
        return a, lp, x, new_mem

    for role in ROLES:
        obs = {k: v for k, v in state.obs[role].items() if k != "critic"}
        mem = state.info["memory"][role]
        if groups is None:
            actions[role], log_probs[role], inputs[role], memory[role] = one(params_by_role[role], obs, mem, keys[role])
            continue
        batch = mem.shape[0]
        split = lambda x: x.reshape(groups, batch // groups, *x.shape[1:])  # noqa: E731
        a, lp, x, m = jax.vmap(one)(params_by_role[role], jax.tree_util.tree_map(split, obs), split(mem),
                                    jax.random.split(keys[role], groups))
        merge = lambda y: y.reshape(batch, *y.shape[2:])  # noqa: E731
        actions[role], log_probs[role], inputs[role], memory[role] = merge(a), merge(lp), merge(x), merge(m)
    state = state.replace(info={**state.info, "memory": memory})
    return actions, log_probs, inputs, state


def make_rollout(env: PredatorPreyEnv, networks: PolicyNetworks, horizon: int, deterministic: bool = False):
    def rollout(params_by_role: dict[str, Any], env_state: State, key):
        def policy_step(state: State, step_key):
            actions, log_probs, inputs, state = act(networks, params_by_role, state, step_key, deterministic)
            next_state = env.step(state, actions)
            per_role = {
                role: dict(
                    actor_obs=inputs[role],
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
                    **{k: next_state.metrics[k]
                       for k in ("planar_speed/predator", "planar_speed/prey", "distance_m", "terrain_level",
                                 "at_level_cap")},
                    # Per-step means over the envs ([T]): every reward term and the collisions.
                    **{k: v.mean() for k, v in next_state.metrics.items() if k.startswith(SUMMED_METRICS)},
                },
            )
            if networks.vision is not None:  # what the estimator learns from (sim/estimator.py)
                step_out["vision"] = {
                    role: dict(lidar=state.obs[role]["lidar"], visible=state.obs[role]["visible"],
                               target=state.obs[role]["estimator_target"])
                    for role in ROLES
                }
            return next_state, step_out

        memory0 = env_state.info["memory"]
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
            vision=None if networks.vision is None else {
                role: {**out["vision"][role], "memory0": memory0[role]} for role in ROLES
            },
        )
        return env_state, trajectory

    return rollout


def terrain_stats(traj: Trajectory, num_levels: int) -> dict[str, jax.Array]:
    """The terrain difficulty distribution of one rollout and what the curriculum judges
    (sim/curriculum.py): outcome counts, steps and mean speed (instinct shaping) reward of
    each role, only over steps on layouts at the env's level cap (`cap/...`). Scalars."""
    from sim.outcome import Outcome

    ended = traj.terminated + traj.truncated > 0
    at_cap = traj.metrics["at_level_cap"] > 0
    stats = {
        f"cap/episodes/{o.name.lower()}": jnp.sum(ended & at_cap & (traj.outcome == o)).astype(jnp.float32)
        for o in Outcome
        if o != Outcome.NONE
    }
    cap_steps = jnp.sum(at_cap).astype(jnp.float32)
    stats["cap/steps"] = cap_steps
    for role in ROLES:
        shaping = traj.roles[role].reward[..., 0]
        stats[f"cap/reward/{role}/shaping"] = jnp.sum(jnp.where(at_cap, shaping, 0.0)) / jnp.maximum(cap_steps, 1.0)
    level = traj.metrics["terrain_level"]
    stats["terrain/level_mean"] = level.mean()
    for i in range(num_levels):
        stats[f"terrain/level_share/{i}"] = jnp.mean(level == i)
    return stats


def rollout_stats(traj: Trajectory, num_levels: int = 1) -> dict[str, jax.Array]:
    """Outcome counts, speeds, reward-group and reward-term means, collisions and the terrain
    difficulty distribution of one rollout (device side, scalars): what the fused trainer logs
    per iteration and an actor sends with each trajectory. `cap/...` counts only steps on
    layouts at the env's level cap: what the curriculum judges."""
    from sim.outcome import Outcome

    ended = traj.terminated + traj.truncated > 0
    stats = {
        f"episodes/{o.name.lower()}": jnp.sum(ended & (traj.outcome == o)).astype(jnp.float32)
        for o in Outcome
        if o != Outcome.NONE
    }
    stats.update(terrain_stats(traj, num_levels))
    for role in ROLES:
        stats[f"planar_speed/{role}"] = traj.metrics[f"planar_speed/{role}"].mean()
    stats["distance_m"] = traj.metrics["distance_m"].mean()
    stats.update({k: v.mean() for k, v in traj.metrics.items() if k.startswith(SUMMED_METRICS)})
    for role in ROLES:
        reward = traj.roles[role].reward  # [T, B, 3]
        for i, group in enumerate(VALUE_HEADS):
            stats[f"reward/{role}/{group}"] = reward[..., i].mean()
    return stats


@flax.struct.dataclass
class MatchResults:
    """The first episode of every lane; arrays are [B]."""

    outcome: jax.Array  # int32 Outcome code (NONE if the lane had not finished)
    length: jax.Array  # int32 policy steps the episode lasted
    finished: jax.Array  # bool
    # With record_lanes = R: the first R lanes' physics state and per-step scalars, [max_steps, R, ...]
    # (rows past a lane's length belong to the next, uncounted episode).
    # Sum of each role's planar speed over the lane's first episode, [B, 2] (predator, prey):
    # / length gives the episode's mean speed.
    planar_speed_sum: jax.Array | None = None
    qpos: jax.Array | None = None  # [max_steps, R, nq]
    scalars: jax.Array | None = None  # [max_steps, R, len(RECORDED_SCALARS)]


RECORDED_SCALARS = ("distance_m", "planar_speed/predator", "planar_speed/prey", "reward/predator", "reward/prey")


def make_match_runner(env: PredatorPreyEnv, networks: PolicyNetworks, groups: int, deterministic: bool = True,
                      steps_per_check: int = 10, record_lanes: int = 0):
    """-> run(params_by_role, env_state, key) -> (env_state, MatchResults), jitted by the caller.

    Steps until every lane's first episode has ended (at most the env's episode_steps, since a
    timeout ends every episode), `steps_per_check` steps between the checks. The env state
    should come from a fresh `reset` so every lane starts a new episode. `record_lanes` > 0 also
    keeps the first lanes' qpos and RECORDED_SCALARS at every step (for match recordings)."""
    if env.num_envs % groups:
        raise ValueError(f"num_envs {env.num_envs} is not a multiple of groups {groups}")
    max_steps = env.config.episode_steps

    def run(params_by_role: dict[str, Any], env_state: State, key):
        batch = env.num_envs
        init = MatchResults(jnp.zeros(batch, jnp.int32), jnp.zeros(batch, jnp.int32), jnp.zeros(batch, bool),
                            planar_speed_sum=jnp.zeros((batch, len(ROLES)), jnp.float32))
        if record_lanes:
            nq = env_state.data.qpos.shape[-1]
            init = init.replace(qpos=jnp.zeros((max_steps, record_lanes, nq), jnp.float32),
                                scalars=jnp.zeros((max_steps, record_lanes, len(RECORDED_SCALARS)), jnp.float32))

        def one_step(carry, step_key):
            state, res, t = carry
            actions, _, _, state = act(networks, params_by_role, state, step_key, deterministic, groups)
            before = state.data.qpos[:record_lanes]  # the pose this step's action was taken from
            state = env.step(state, actions)
            newly = (state.done > 0) & ~res.finished
            speed = jnp.stack([state.metrics[f"planar_speed/{r}"] for r in ROLES], -1)
            new = res.replace(
                outcome=jnp.where(newly, state.outcome, res.outcome),
                length=jnp.where(newly, t + 1, res.length),
                finished=res.finished | newly,
                planar_speed_sum=res.planar_speed_sum + jnp.where(res.finished[:, None], 0.0, speed),
            )
            if record_lanes:
                row = jnp.minimum(t, max_steps - 1)
                values = jnp.stack(
                    [state.metrics[k][:record_lanes] for k in RECORDED_SCALARS[:3]]
                    + [sum(state.reward[r][g] for g in VALUE_HEADS)[:record_lanes] for r in ROLES], -1)
                new = new.replace(qpos=res.qpos.at[row].set(before), scalars=res.scalars.at[row].set(values))
            return (state, new, t + 1), None

        def body(carry):
            (state, res, t), k = carry
            k, sub = jax.random.split(k)
            inner, _ = jax.lax.scan(one_step, (state, res, t), jax.random.split(sub, steps_per_check))
            return inner, k

        def cond(carry):
            (_, res, t), _ = carry
            return ~jnp.all(res.finished) & (t < max_steps + steps_per_check)

        (env_state, results, _), _ = jax.lax.while_loop(cond, body, ((env_state, init, jnp.int32(0)), key))
        return env_state, results

    return run
