"""The estimator's own update: `train_fraction` trains on a random share of the envs, and only
those envs' windows reach the gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from services.learner import estimator_training
from sim import make_env
from sim.networks import networks_for
from tests.sim.conftest import SMALL_LIDAR, estimator_batch


def test_a_partial_update_learns_only_from_the_drawn_envs():
    networks = networks_for(make_env("flat", obs="full_vision", num_envs=1, lidar=SMALL_LIDAR))
    params = networks.init(jax.random.PRNGKey(0))["estimator"]
    cfg = estimator_training.EstimatorTrainConfig(minibatches=2, train_fraction=0.5)
    opt_state = estimator_training.optimizer(cfg).init(params)
    batch, key = estimator_batch(jax.random.PRNGKey(1), t=3, b=8, all_visible=True), jax.random.PRNGKey(2)
    order = np.asarray(estimator_training.training_order(key, 8, cfg))
    assert order.shape == (2, 2) and len(set(order.ravel())) == 4
    left_out = np.setdiff1d(np.arange(8), order.ravel())
    update = jax.jit(lambda b: estimator_training.update(params, opt_state, b, networks, cfg, key)[0])
    base = update(batch)
    # Wild targets in the envs that were not drawn change nothing; in a drawn env they do.
    unseen = update(batch._replace(target=batch.target.at[:, left_out].add(1e3)))
    seen = update(batch._replace(target=batch.target.at[:, order[0, 0]].add(1e3)))
    diff = lambda a, b: max(float(jnp.max(jnp.abs(x - y))) for x, y in  # noqa: E731
                            zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))
    assert diff(base, unseen) == 0.0
    assert diff(base, seen) > 1e-6
    assert diff(base, params) > 0.0


def test_train_fraction_and_splits_are_checked():
    with pytest.raises(ValueError, match="train_fraction"):
        estimator_training.EstimatorTrainConfig(train_fraction=0.0)
    with pytest.raises(ValueError, match="train_fraction"):
        estimator_training.EstimatorTrainConfig(train_fraction=1.5)
    assert estimator_training.EstimatorTrainConfig(minibatches=4, train_fraction=0.25).training_envs(4096) == 1024
    assert estimator_training.EstimatorTrainConfig(minibatches=4).training_envs(4096) == 4096
    with pytest.raises(ValueError, match="does not split"):
        estimator_training.EstimatorTrainConfig(minibatches=4).training_envs(10)
    with pytest.raises(ValueError, match="does not split"):
        estimator_training.EstimatorTrainConfig(minibatches=4, train_fraction=0.1).training_envs(16)
