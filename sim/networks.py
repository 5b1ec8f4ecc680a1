"""Policy and value networks (paper §3.4, Appendix A), shared by actors, learners and evaluator.

- Actor: MLP [512, 256, 128] ELU -> mean of a diagonal Gaussian over the 12 joint actions, with
  a learned state-independent log-std initialised at log(1.2).
- Critic: the same trunk on the privileged critic observation, with three value heads, one per
  reward group (`shaping`, `sparse`, `regularization`, eq. 12); their advantages are summed
  for PPO.
- Observation normalisation: brax's running statistics (a pytree with a pure `update`), which
  runs unchanged on jax 0.9.2 (CPU here) and jax 0.11.2 (the GPU machine).

A role's `PolicyParams` is everything an actor needs to act: actor weights and the actor
normaliser. The learner additionally owns the critic and its normaliser.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from sim.mjx_import import running_statistics

VALUE_HEADS = ("shaping", "sparse", "regularization")
HIDDEN = (512, 256, 128)
INIT_STD = 1.2
LOG_2PI = math.log(2 * math.pi)


class Actor(nn.Module):
    action_size: int
    hidden: Sequence[int] = HIDDEN
    init_std: float = INIT_STD

    @nn.compact
    def __call__(self, obs):
        x = obs
        for width in self.hidden:
            x = nn.elu(nn.Dense(width)(x))
        # A small last layer keeps the initial mean near the standing pose (action 0).
        mean = nn.Dense(self.action_size, kernel_init=nn.initializers.orthogonal(0.01))(x)
        log_std = self.param("log_std", nn.initializers.constant(math.log(self.init_std)), (self.action_size,))
        return mean, jnp.broadcast_to(log_std, mean.shape)


class Critic(nn.Module):
    hidden: Sequence[int] = HIDDEN

    @nn.compact
    def __call__(self, obs):
        x = obs
        for width in self.hidden:
            x = nn.elu(nn.Dense(width)(x))
        return nn.Dense(len(VALUE_HEADS))(x)  # [..., 3] in VALUE_HEADS order


def init_normalizer(size: int):
    return running_statistics.init_state(jax.ShapeDtypeStruct((size,), jnp.float32))


def normalize(normalizer, obs):
    # Clipped to +-10 std as in brax's PPO; constant slots (flags, zero height scans) stay finite
    # because the std is floored at 1e-6 and their centred value is 0.
    return jnp.clip(running_statistics.normalize(obs, normalizer), -10.0, 10.0)


def update_normalizer(normalizer, obs):
    """obs [..., size]: every leading axis is a batch axis."""
    return running_statistics.update(normalizer, obs.reshape(-1, obs.shape[-1]))


def gaussian_log_prob(action, mean, log_std):
    """Log-density of the (unclipped) action under N(mean, exp(log_std)^2), summed over dims."""
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * LOG_2PI, axis=-1)


def gaussian_entropy(log_std):
    return jnp.sum(log_std + 0.5 * (1.0 + LOG_2PI), axis=-1)


class PolicyNetworks:
    """The apply functions of one role's actor and critic, plus parameter initialisation.

    With `vision` (a VisionSpec), the actor's input is the env's actor observation followed by
    the estimator's [sg(latent), visibility] (sim/estimator.py), and the role's params carry
    the estimator's weights under "estimator" (trained by its own optimiser, not by PPO) and
    "estimator_truth" (1.0: the actor gets the ground-truth visibility instead of the estimate).
    """

    def __init__(self, actor_obs_size: int, critic_obs_size: int, action_size: int, vision: "VisionSpec | None" = None):
        self.vision = vision
        self.env_actor_obs_size = actor_obs_size
        if vision is not None:
            actor_obs_size += vision.config.actor_extra
        self.actor = Actor(action_size)
        self.critic = Critic()
        self.actor_obs_size = actor_obs_size
        self.critic_obs_size = critic_obs_size
        self.action_size = action_size

    def init(self, key) -> dict[str, Any]:
        k_actor, k_critic, k_estimator = jax.random.split(key, 3)
        params = {
            "actor": self.actor.init(k_actor, jnp.zeros((1, self.actor_obs_size))),
            "critic": self.critic.init(k_critic, jnp.zeros((1, self.critic_obs_size))),
            "actor_normalizer": init_normalizer(self.actor_obs_size),
            "critic_normalizer": init_normalizer(self.critic_obs_size),
        }
        if self.vision is not None:
            from sim import estimator

            params["estimator"] = estimator.init(self.vision.config, k_estimator, self.vision.rays, self.vision.history_len)
            params["estimator_truth"] = jnp.ones(())
        return params

    def estimator_history(self, actor_obs):
        """The proprio history [B, H, 33] inside the env's actor observation."""
        v = self.vision
        h = actor_obs[..., v.history_slice]
        return h.reshape(h.shape[:-1] + (v.history_len, h.shape[-1] // v.history_len))

    def actor_input(self, params, obs: dict[str, jax.Array], memory):
        """(the actor's input [B, actor_obs_size], the new estimator memory) for one role."""
        if self.vision is None:
            return obs["actor"], memory
        from sim import estimator

        out = estimator.Estimator(self.vision.config).apply(
            params["estimator"], self.vision.encode(obs["lidar"]),
            self.estimator_history(obs["actor"]), memory,
        )
        extra = estimator.actor_extra(out, obs["visible"], params["estimator_truth"])
        return jnp.concatenate([obs["actor"], extra], -1), out.memory

    def distribution(self, params, actor_obs):
        """-> (mean, log_std) of the action distribution."""
        return self.actor.apply(params["actor"], normalize(params["actor_normalizer"], actor_obs))

    def value(self, params, critic_obs):
        """-> [..., 3] values, one per reward group."""
        return self.critic.apply(params["critic"], normalize(params["critic_normalizer"], critic_obs))

    def act(self, params, actor_obs, key, deterministic: bool = False):
        """-> (action, log_prob). The action is unclipped; the env clips it to [-1, 1]."""
        mean, log_std = self.distribution(params, actor_obs)
        if deterministic:
            return mean, gaussian_log_prob(mean, mean, log_std)
        action = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        return action, gaussian_log_prob(action, mean, log_std)


def policy_params(params):
    """The part of a role's params that acting needs (what actors and the evaluator receive)."""
    out = {"actor": params["actor"], "actor_normalizer": params["actor_normalizer"]}
    for key in ("estimator", "estimator_truth"):
        if key in params:
            out[key] = params[key]
    return out


class VisionSpec:
    """What the policy side needs to run the estimator for an env's vision variant."""

    def __init__(self, env):
        from sim.observations import slot_offsets

        self.config = env.config.estimator
        self.rays = env.config.lidar.rays
        self.history_len = env.config.observation.history_len
        self.history_slice = slot_offsets(env.actor_slots)["proprio_history"]
        self.encode = env.lidar.scan_codes  # uint8 range codes [B, K] -> the eq. 9 points, factored


def networks_for(env) -> PolicyNetworks:
    """The policy networks of an env's observation variant (the estimator for vision)."""
    vision = VisionSpec(env) if env.lidar is not None else None
    return PolicyNetworks(env.obs_size["actor"], env.obs_size["critic"], env.action_size, vision)
