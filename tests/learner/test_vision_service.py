"""Vision trajectories through the service pipeline's format: an actor's rollout, compacted
with its VisionCompact, encoded on the wire, decoded by a learner, rebuilt to the same PPO and
estimator inputs, and one learner update that trains the estimator."""

import jax
import numpy as np

from services.common import wire
from services.learner.service import Learner, load_learner_file
from sim import compact
from sim.env import ROLE_ONE_HOT
from sim.networks import networks_for, policy_params
from sim.rollout import make_rollout

OVERRIDES = {"env.obs": "full_vision", "env.lidar.beams": 4, "env.lidar.azimuths": 24, "learner.max_truncated": 8,
             "env.episode_steps": 5, "ppo.minibatches": 2, "estimator.minibatches": 2}


def test_a_vision_trajectory_travels_and_trains_the_estimator_on_the_learner(tmp_path):
    file = load_learner_file(None, {**OVERRIDES, "learner.checkpoint_dir": str(tmp_path / "ckpt")})
    env = file.env.make(4)
    networks = networks_for(env)
    params = {r: policy_params(networks.init(jax.random.PRNGKey(i))) for i, r in enumerate(("predator", "prey"))}
    state, traj = jax.jit(make_rollout(env, networks, horizon=8))(params, env.reset(jax.random.PRNGKey(0)),
                                                                   jax.random.PRNGKey(1))
    layout = compact.Layout(env.config.observation, "full_vision", ROLE_ONE_HOT["prey"])
    c = compact.compact(layout, traj.roles["prey"], traj.terminated, traj.truncated, 8)
    v = compact.compact_vision(networks.env_actor_obs_size, traj.roles["prey"], traj.vision["prey"])
    c = compact.with_behaviour_log_prob(layout, c, networks, params["prey"], v)
    arrays = {**compact.to_arrays(jax.device_get(c)), **compact.vision_to_arrays(jax.device_get(v))}
    payload = wire.encode(wire.Message("trajectory", "prey", arrays, param_version=1, actor_id="a"))
    print(f"{len(payload) / (8 * 4):.0f} bytes per agent-step with {env.config.lidar.rays} rays")

    learner = Learner(file, "prey")
    (c2, v2), lag = learner.parse("k", payload, version=1)
    assert lag == 0
    np.testing.assert_array_equal(np.asarray(v2.lidar), np.asarray(traj.vision["prey"]["lidar"]))
    rebuilt, _, _ = compact.rebuild(learner.layout, c2, v2)
    np.testing.assert_allclose(np.asarray(rebuilt.actor_obs), np.asarray(traj.roles["prey"].actor_obs),
                               atol=2e-2, rtol=2e-3)  # float16 on the wire

    learner_state, _ = learner.initial_state()
    opt = __import__("services.learner.estimator_training", fromlist=["x"]).optimizer(file.estimator).init(
        learner_state.params["estimator"])
    new_state, _, metrics = learner._update(learner_state, opt, c2, v2, jax.random.PRNGKey(2))
    assert np.isfinite(float(metrics["estimator/loss"])) and np.isfinite(float(metrics["loss/value"]))
    moved = jax.tree_util.tree_map(lambda a, b: float(np.abs(np.asarray(a) - np.asarray(b)).max()),
                                   learner_state.params["estimator"], new_state.params["estimator"])
    assert max(jax.tree_util.tree_leaves(moved)) > 0

    # A vision trajectory without its vision arrays is rejected and counted, not a crash.
    bare = wire.encode(wire.Message("trajectory", "prey", compact.to_arrays(jax.device_get(c)), param_version=1))
    assert learner.parse("k", bare, version=1) is None
    assert learner.rejected.snapshot()
