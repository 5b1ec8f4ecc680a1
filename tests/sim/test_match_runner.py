"""The evaluator's match runner: grouped params act per lane block; one counted episode per lane."""

import jax
import numpy as np
import pytest

from sim import make_env
from sim.networks import PolicyNetworks, policy_params
from sim.outcome import Outcome
from sim.rollout import act, make_match_runner
from sim.scene import ROLES

GROUPS = 2


@pytest.fixture(scope="module")
def setup():
    env = make_env("flat", obs="privileged", num_envs=4, episode_steps=12)
    networks = PolicyNetworks(env.obs_size["actor"], env.obs_size["critic"], env.action_size)
    per_group = [
        {role: policy_params(networks.init(jax.random.PRNGKey(10 * g + i))) for i, role in enumerate(ROLES)}
        for g in range(GROUPS)
    ]
    stacked = {role: jax.tree_util.tree_map(lambda *x: np.stack(x), *[p[role] for p in per_group]) for role in ROLES}
    runner = jax.jit(make_match_runner(env, networks, GROUPS, deterministic=True, steps_per_check=5))
    return env, networks, per_group, stacked, runner


def test_each_lane_block_acts_with_its_own_params(setup):
    env, networks, per_group, stacked, _ = setup
    state = env.reset(jax.random.PRNGKey(0))
    actions, _, _, _ = act(networks, stacked, state, jax.random.PRNGKey(1), True, groups=GROUPS)
    block = env.num_envs // GROUPS
    for g in range(GROUPS):
        for role in ROLES:
            obs = state.obs[role]["actor"][g * block : (g + 1) * block]
            want, _ = networks.act(per_group[g][role], obs, None, deterministic=True)
            np.testing.assert_allclose(actions[role][g * block : (g + 1) * block], want, rtol=1e-5, atol=1e-6)
    # the two groups' params differ, so their actions do
    assert not np.allclose(actions["predator"][:block], actions["predator"][block:])


def test_standing_policies_play_to_the_timeout_once(setup):
    env, _, _, stacked, runner = setup
    _, res = runner(stacked, env.reset(jax.random.PRNGKey(2)), jax.random.PRNGKey(3))
    assert np.all(res.finished)
    # near-zero initial actions hold the standing pose: every lane times out at step 12 exactly
    np.testing.assert_array_equal(res.outcome, Outcome.TIMEOUT)
    np.testing.assert_array_equal(res.length, 12)


def test_a_capture_on_the_first_step_is_counted_once(setup):
    env, _, _, stacked, runner = setup
    state = env.reset(jax.random.PRNGKey(4), spawn={"predator": (0.0, 0.0, 0.0), "prey": (0.3, 0.0, 0.0)})
    _, res = runner(stacked, state, jax.random.PRNGKey(5))
    np.testing.assert_array_equal(res.outcome, Outcome.CAUGHT)
    np.testing.assert_array_equal(res.length, 1)
