"""benchmarks/std_drift.py: the bandit it runs PPO on, and its Adam model of how fast the entropy
bonus grows the action std (issue 26), checked against the real `ppo.update`."""

import dataclasses
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np

from services.learner import ppo
from sim.networks import PolicyNetworks
from tests.league_db.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import std_drift  # noqa: E402

NETWORKS = PolicyNetworks(actor_obs_size=6, critic_obs_size=5, action_size=12)


def test_the_bandit_pays_for_small_actions_only_within_the_clip():
    params = NETWORKS.init(jax.random.PRNGKey(0))
    traj = std_drift.bandit_trajectory(NETWORKS, params, jax.random.PRNGKey(1), horizon=4, num_envs=16,
                                       beta=2.0, clip=0.5, sigma=0.0)
    assert traj.action.shape == (4, 16, 12) and traj.reward.shape == (4, 16, 3)
    assert traj.bootstrap_critic_obs.shape == (16, 5)
    expected = -2.0 * jnp.mean(jnp.square(jnp.clip(traj.action, -0.5, 0.5)), -1)
    np.testing.assert_allclose(traj.reward[..., 0], expected, rtol=1e-6)
    assert float(jnp.abs(traj.reward[..., 1:]).max()) == 0.0
    assert float(traj.reward[..., 0].min()) >= -2.0 * 0.25 - 1e-6  # noise past the clip costs nothing more
    assert float(jnp.abs(traj.action).max()) > 0.5  # the policy's std (1.2) does reach past it


def test_the_model_s_drift_is_the_bonus_against_the_minibatch_noise():
    cfg = ppo.PPOConfig()  # entropy_coef 0.01
    steps = cfg.epochs * cfg.minibatches
    assert std_drift.predicted_drift_per_update(dataclasses.replace(cfg, entropy_coef=0.0), 32, 256) == 0.0
    # N = 32 * 256 / 4 = 2048 agent-steps a minibatch: noise sqrt(2 / 2048) = 0.03125.
    mu, noise = 0.01, math.sqrt(2.0 / 2048)
    assert math.isclose(std_drift.predicted_drift_per_update(cfg, 32, 256),
                        steps * cfg.learning_rate * mu / math.hypot(mu, noise))
    # A bigger batch means less noise, so a faster drift, bounded by lr per SGD step.
    drifts = [std_drift.predicted_drift_per_update(cfg, 32, n) for n in (256, 2048, 24000)]
    assert drifts[0] < drifts[1] < drifts[2] < steps * cfg.learning_rate


def test_with_a_silent_reward_the_entropy_bonus_alone_grows_the_std_at_the_model_s_rate():
    """The claim behind set d's arms, on the real update: with no reward signal, log std climbs
    at about the model's rate, and without the bonus it does not climb."""
    # target_kl off: on 32-sample minibatches of pure-noise advantages the means' fit to the
    # noise passes it within an update, and the model is of the bonus alone, step by step
    cfg = dataclasses.replace(ppo.PPOConfig(), entropy_coef=1.0, learning_rate=1e-3, max_action_std=None,
                              target_kl=None)
    kwargs = dict(horizon=8, num_envs=16, iterations=6, beta=0.0, clip=1.0, sigma=1.0, seed=0)
    stds = std_drift.run_arm(NETWORKS, cfg, **kwargs)
    measured = math.log(stds[-1] / stds[0]) / (len(stds) - 1)
    predicted = std_drift.predicted_drift_per_update(cfg, 8, 16)
    assert 0.5 * predicted < measured < 1.2 * predicted, (measured, predicted, stds)
    silent = std_drift.run_arm(NETWORKS, dataclasses.replace(cfg, entropy_coef=0.0), **kwargs)
    assert abs(math.log(silent[-1] / silent[0])) < 0.25 * measured * (len(stds) - 1), silent
