"""Training the vision policies' opponent-state estimator beside PPO (paper §3.6, eq. 23).

Its own optimiser (Adam), its own minibatches: the rollout window is split over envs, never
over time, so each minibatch replays whole 32-step windows with truncated BPTT from the stored
memory (`sim/estimator.loss`). PPO never updates the estimator (the actor reads its latent
through stop-gradient), and the estimator's loss never reaches the actor.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import optax

from sim import estimator


@dataclasses.dataclass(frozen=True)
class EstimatorTrainConfig:
    learning_rate: float = 3e-4
    max_grad_norm: float = 1.0
    minibatches: int = 4
    """Splits of the envs axis per update (the whole window each)."""
    ground_truth_visibility_updates: int = 100
    """For this many first updates the actor gets the true visibility, not the estimate."""
    position_weight: float = 1.0
    velocity_weight: float = 1.0
    train_fraction: float = 1.0
    """Share of the envs whose windows train the estimator each update, drawn afresh every
    update. Its truncated BPTT re-encodes every step's point cloud, the largest part of a vision
    update; 1.0 (all envs) is the paper's setting, less trades estimator samples for speed."""

    def __post_init__(self):
        if not 0.0 < self.train_fraction <= 1.0:
            raise ValueError(f"estimator train_fraction must be in (0, 1], not {self.train_fraction}")
        if self.minibatches < 1:
            raise ValueError(f"estimator minibatches must be >= 1, not {self.minibatches}")

    def training_envs(self, num_envs: int) -> int:
        """How many envs one update trains on (a multiple of `minibatches`)."""
        n = int(round(num_envs * self.train_fraction)) // self.minibatches * self.minibatches
        if n < self.minibatches or (self.train_fraction == 1.0 and num_envs % self.minibatches):
            raise ValueError(f"num_envs {num_envs} x estimator train_fraction {self.train_fraction} does not split "
                             f"into estimator minibatches {self.minibatches}")
        return n


def training_order(key, num_envs: int, cfg: EstimatorTrainConfig):
    """The envs one update trains on, as [minibatches, envs each]: a random draw of
    `cfg.training_envs(num_envs)` of them."""
    return jax.random.permutation(key, num_envs)[: cfg.training_envs(num_envs)].reshape(cfg.minibatches, -1)


def optimizer(cfg: EstimatorTrainConfig):
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.learning_rate))


def batch_of(networks, traj_role, vision, terminated, truncated) -> estimator.EstimatorBatch:
    """One role's estimator batch from a rollout (sim/rollout.Trajectory)."""
    done = (terminated + truncated) > 0
    starts = jnp.concatenate([jnp.zeros_like(done[:1]), done[:-1]], 0).astype(jnp.float32)
    return estimator.EstimatorBatch(
        lidar=vision["lidar"], history=networks.estimator_history(traj_role.actor_obs[..., : networks.env_actor_obs_size]),
        visible=vision["visible"], target=vision["target"], starts=starts, memory0=vision["memory0"],
    )


def update(params, opt_state, batch: estimator.EstimatorBatch, networks, cfg: EstimatorTrainConfig, key):
    """One pass over the window (the envs of `training_order`) in `minibatches` env splits
    -> (params, opt_state, metrics)."""
    opt = optimizer(cfg)
    order = training_order(key, batch.memory0.shape[0], cfg)
    grad_fn = jax.value_and_grad(estimator.loss, has_aux=True)

    def minibatch(carry, idx):
        params, opt_state = carry
        part = estimator.EstimatorBatch(
            lidar=batch.lidar[:, idx], history=batch.history[:, idx], visible=batch.visible[:, idx],
            target=batch.target[:, idx], starts=batch.starts[:, idx], memory0=batch.memory0[idx],
        )
        (_, metrics), grads = grad_fn(params, networks.vision.config, networks.vision.encode, part,
                                      cfg.position_weight, cfg.velocity_weight)
        updates, opt_state = opt.update(grads, opt_state, params)
        metrics["estimator/grad_norm"] = optax.tree_utils.tree_norm(grads)
        return (optax.apply_updates(params, updates), opt_state), metrics

    (params, opt_state), metrics = jax.lax.scan(minibatch, (params, opt_state), order)
    return params, opt_state, jax.tree_util.tree_map(jnp.mean, metrics)


def train_learner(learner, estimator_opt, batch: estimator.EstimatorBatch, networks, cfg: EstimatorTrainConfig, key):
    """The estimator step after a PPO update: trains `learner.params["estimator"]` on the
    window and sets the ground-truth-visibility flag for the next rollouts ->
    (learner, estimator_opt, metrics)."""
    params, estimator_opt, metrics = update(learner.params["estimator"], estimator_opt, batch, networks, cfg, key)
    truth = (learner.update_step < cfg.ground_truth_visibility_updates).astype(jnp.float32)
    return learner.replace(params={**learner.params, "estimator": params, "estimator_truth": truth}), estimator_opt, metrics
