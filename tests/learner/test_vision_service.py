"""Vision trajectories through the service pipeline's format, in one process: an actor-pool
worker's rollout (compacted with its VisionCompact), encoded on the wire, decoded by a
learner, rebuilt to the same PPO inputs (PPO's ratio is 1 on fresh data), and one learner
update that trains the estimator."""

import threading

import jax
import numpy as np

from services.actor_pool.service import Worker, load_actor_pool_file
from services.common import wire
from services.learner.service import Learner, load_learner_file
from sim import compact
from sim.networks import gaussian_log_prob

SHARED = {"env.obs": "full_vision", "env.lidar.beams": 4, "env.lidar.azimuths": 24, "env.episode_steps": 5}


def test_a_vision_trajectory_travels_and_trains_the_estimator_on_the_learner(tmp_path):
    pool = load_actor_pool_file(None, {**SHARED, "actor_pool.num_envs": 4, "actor_pool.horizon": 8,
                                       "actor_pool.max_truncated": 8, "actor_pool.state_dir": str(tmp_path)})
    worker = Worker(pool, 0, threading.Event())
    params = {r: worker.template for r in ("predator", "prey")}
    _, out, _, _ = worker.step(params, worker.env.reset(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))
    arrays = worker._arrays(jax.device_get(out["prey"]))
    assert arrays["vision/lidar"].dtype == np.uint8 and arrays["vision/lidar"].shape == (8, 4, 96)
    payload = wire.encode(wire.Message("trajectory", "prey", arrays, param_version=1, actor_id="a"))

    file = load_learner_file(None, {**SHARED, "learner.max_truncated": 8, "ppo.minibatches": 2,
                                    "estimator.minibatches": 2, "learner.checkpoint_dir": str(tmp_path / "ckpt"),
                                    "learner.compile_ahead_for": [8, 4]})
    learner = Learner(file, "prey")
    (c, v, stats, _), behaviour_version = learner.decode("k", payload)
    assert stats == {}  # this message carries no rollout statistics
    assert behaviour_version == 1
    rebuilt, _, _ = compact.rebuild(learner.layout, c, v)
    assert rebuilt.actor_obs.shape[-1] == learner.networks.actor_obs_size
    mean, log_std = learner.networks.distribution(worker.template, rebuilt.actor_obs)
    np.testing.assert_allclose(np.asarray(gaussian_log_prob(rebuilt.action, mean, log_std)), np.asarray(c.log_prob),
                               atol=1e-3)  # the behaviour log-prob the actor sent: ratio 1

    state, served = learner.resume()
    assert served.version == 1 and served.checkpoint_id == "" and state.estimator_opt  # the estimator's Adam
    # Compiled ahead on zeros of the worker's 8 x 4 rollout: the worker's real trajectory, placed
    # as the decoder places it, runs that compiled update.
    assert learner.compile_ahead(state) and learner.step._cache_size() == 1
    new_state, metrics = learner.step(state, learner.place(compact.join_with_vision([(c, v)])))
    assert learner.step._cache_size() == 1
    assert np.isfinite(float(metrics["estimator/loss"])) and np.isfinite(float(metrics["loss/value"]))
    moved = jax.tree_util.tree_map(lambda a, b: float(np.abs(np.asarray(a) - np.asarray(b)).max()),
                                   state.ppo.params["estimator"], new_state.ppo.params["estimator"])
    assert max(jax.tree_util.tree_leaves(moved)) > 0
    assert int(new_state.ppo.update_step) == int(state.ppo.update_step) + 1
    assert not np.array_equal(np.asarray(new_state.key), np.asarray(state.key))  # the next update's key

    # A vision trajectory without its vision arrays is rejected and counted, not a crash.
    bare = {k: a for k, a in arrays.items() if not k.startswith(compact.VISION_PREFIX)}
    assert learner.decode("k", wire.encode(wire.Message("trajectory", "prey", bare, param_version=1))) is None
    assert learner.rejected.snapshot()
