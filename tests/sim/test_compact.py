"""Small trajectories: the learner's rebuild equals the env's own observations."""

import jax
import numpy as np
import pytest

from sim import compact, make_env
from sim.env import ROLE_ONE_HOT
from sim.networks import PolicyNetworks, policy_params
from sim.rollout import make_rollout

T = 12


@pytest.fixture(scope="module")
def short_episodes():
    # 5-step episodes: several timeouts (truncations) and resets inside a 12-step rollout.
    env = make_env("flat", num_envs=3, episode_steps=5)
    networks = PolicyNetworks(env.obs_size["actor"], env.obs_size["critic"], env.action_size)
    params = {role: policy_params(networks.init(jax.random.PRNGKey(i))) for i, role in enumerate(("predator", "prey"))}
    rollout = jax.jit(make_rollout(env, networks, T))
    state = env.reset(jax.random.PRNGKey(0))
    state, _ = rollout(params, state, jax.random.PRNGKey(1))  # start mid-episode: a real history window
    state, traj = rollout(params, state, jax.random.PRNGKey(2))
    return env, networks, params, traj


def test_rebuild_reproduces_the_env_observations(short_episodes):
    env, _, _, traj = short_episodes
    assert float(traj.truncated.sum()) >= 3  # the test covers truncations
    for role in ("predator", "prey"):
        layout = compact.Layout(env.config.observation, "privileged", ROLE_ONE_HOT[role])
        c = compact.compact(layout, traj.roles[role], traj.terminated, traj.truncated, max_truncated=16)
        arrays = compact.to_arrays(c)
        rebuilt, terminated, truncated = compact.rebuild(layout, compact.from_arrays(arrays, layout, 16))
        original = traj.roles[role]
        tol = dict(rtol=2e-3, atol=2e-3)  # float16 on the wire
        np.testing.assert_allclose(rebuilt.actor_obs, original.actor_obs, **tol)
        np.testing.assert_allclose(rebuilt.critic_obs, original.critic_obs, **tol)
        np.testing.assert_allclose(rebuilt.bootstrap_critic_obs, original.bootstrap_critic_obs, **tol)
        mask = np.asarray(traj.truncated) > 0
        np.testing.assert_allclose(np.asarray(rebuilt.final_critic_obs)[mask],
                                   np.asarray(original.final_critic_obs)[mask], **tol)
        np.testing.assert_array_equal(terminated, traj.terminated)
        np.testing.assert_array_equal(truncated, traj.truncated)


def test_wire_size_is_under_256_bytes_per_agent_step(short_episodes):
    env, _, _, traj = short_episodes
    layout = compact.Layout(env.config.observation, "privileged", ROLE_ONE_HOT["prey"])
    c = compact.compact(layout, traj.roles["prey"], traj.terminated, traj.truncated, max_truncated=16)
    # At T = 32 the once-per-rollout parts (history window, bootstrap) spread over 32 steps; this
    # 12-step test with 5-step episodes (a timeout every 5 steps) is a worst case for both.
    per_step = compact.bytes_per_agent_step(compact.to_arrays(c), T, 3)
    full = (env.obs_size["actor"] + env.obs_size["critic"]) * 4
    assert per_step < 0.25 * full
    steady = sum(a.nbytes for k, a in compact.to_arrays(c).items()
                 if k in ("features", "action", "log_prob", "reward", "flags")) / (T * 3)
    assert steady <= 256 - 40  # 40 B left for the history window and bootstrap at T = 32


def test_recomputed_behaviour_log_prob_gives_ratio_one_on_the_learner(short_episodes):
    env, networks, params, traj = short_episodes
    layout = compact.Layout(env.config.observation, "privileged", ROLE_ONE_HOT["prey"])
    c = compact.for_learner(layout, traj.roles["prey"], traj.terminated, traj.truncated, 16, networks, params["prey"])
    rebuilt, _, _ = compact.rebuild(layout, c)
    from sim.networks import gaussian_log_prob

    mean, log_std = networks.distribution(params["prey"], rebuilt.actor_obs)
    np.testing.assert_allclose(gaussian_log_prob(rebuilt.action, mean, log_std), rebuilt.log_prob, atol=1e-4)
