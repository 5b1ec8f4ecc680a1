"""The game's rules on the env: standing, falls, capture, timeout, rewards, observations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import Outcome, observations
from sim.scene import SPAWN_HEIGHT_M

from .conftest import spawn_state, with_qvel, zero_actions

DT = 0.02  # policy step; reward weights are per second (RewardConfig.scale_by_dt)
STANDING_SHAPING = 7.0 * DT  # eq. 15 with no motion: 7 x 1 per second
FAR = {"predator": (-2.0, 0.0, 0.0), "prey": (2.0, 0.0, 0.0)}


def run(env, state, steps, actions=None):
    actions = actions or zero_actions(env)
    outcomes, dones = [], []
    for _ in range(steps):
        state = env.step(state, actions)
        outcomes.append(int(state.outcome[0]))
        dones.append(float(state.done[0]))
    return state, outcomes, dones


def base_height(env, state, role):
    return float(state.data.qpos[0, env.ids.robot(role).root_qpos + 2])


def test_zero_action_keeps_both_robots_standing_for_two_seconds(env1):
    state = spawn_state(env1, **FAR)
    state, outcomes, _ = run(env1, state, 100)  # 100 policy steps = 2 s
    assert set(outcomes) == {int(Outcome.NONE)}
    for role in ("predator", "prey"):
        # Settled on its legs: the PD sag puts the trunk at ~0.26 m (0.287 m with rigid joints).
        assert 0.24 < base_height(env1, state, role) < SPAWN_HEIGHT_M
        gravity = np.asarray(state.obs[role]["actor"][0, 6:9])
        np.testing.assert_allclose(gravity, [0, 0, -1], atol=0.05)


def test_flipped_robot_is_fell_on_the_first_step(env1):
    state = spawn_state(env1, **FAR)
    r = env1.ids.predator
    qpos = state.data.qpos.at[0, r.root_qpos + 3 : r.root_qpos + 7].set(jnp.array([0.0, 1.0, 0.0, 0.0]))
    qpos = qpos.at[0, r.root_qpos + 2].set(0.4)  # upside down, clear of the floor
    state = state.replace(data=state.data.replace(qpos=qpos))
    state = env1.step(state, zero_actions(env1))
    assert int(state.outcome[0]) == Outcome.PRED_FELL
    assert float(state.done[0]) == 1.0
    assert float(state.info["terminated"][0]) == 1.0 and float(state.info["truncated"][0]) == 0.0
    assert float(state.reward["predator"]["sparse"][0]) == pytest.approx(-10.0 * DT)


def test_tilted_robot_is_fell(env1):
    state = spawn_state(env1, **FAR)
    r = env1.ids.prey
    # 60 deg roll: |g_y| = sin 60 = 0.87 > 0.7 (eq. 16).
    quat = jnp.array([np.cos(np.pi / 6), np.sin(np.pi / 6), 0.0, 0.0])
    qpos = state.data.qpos.at[0, r.root_qpos + 3 : r.root_qpos + 7].set(quat)
    state = env1.step(state.replace(data=state.data.replace(qpos=qpos)), zero_actions(env1))
    assert int(state.outcome[0]) == Outcome.PREY_FELL


def test_robots_half_a_metre_apart_are_caught(env1):
    state = spawn_state(env1, predator=(0.0, 0.0, 0.0), prey=(0.5, 0.0, 0.0))
    state = env1.step(state, zero_actions(env1))
    assert int(state.outcome[0]) == Outcome.CAUGHT
    assert float(state.info["terminated"][0]) == 1.0
    # Caught on the first step: the catch reward is 50 x time-to-go (1000/1000) x dt (0.02 s).
    assert float(state.reward["predator"]["sparse"][0]) == pytest.approx(50.0 * DT)
    assert float(state.reward["prey"]["sparse"][0]) == pytest.approx(-10.0 * DT)
    # Auto-reset: the new episode starts at step 0 with the robots spawned >= 2 m apart.
    assert int(state.info["step"][0]) == 0
    qpos = state.data.qpos[0]
    p, q = env1.ids.predator.root_qpos, env1.ids.prey.root_qpos
    assert float(jnp.linalg.norm(qpos[p : p + 2] - qpos[q : q + 2])) >= 2.0


def test_timeout_at_exactly_step_1000(env1):
    state = spawn_state(env1, **FAR)
    state, outcomes, dones = run(env1, state, 1000)
    assert outcomes[:999] == [int(Outcome.NONE)] * 999
    assert outcomes[999] == Outcome.TIMEOUT
    assert dones.index(1.0) == 999
    assert float(state.info["truncated"][0]) == 1.0 and float(state.info["terminated"][0]) == 0.0
    assert float(state.reward["prey"]["sparse"][0]) == pytest.approx(50.0 * DT)  # survival
    assert int(state.metrics["episode_length"][0]) == 1000


def _shaping_after_one_step(env, predator, prey, role, velocity):
    state = with_qvel(env, spawn_state(env, predator=predator, prey=prey), role, velocity)
    state = env.step(state, zero_actions(env))
    return float(state.reward[role]["shaping"][0])


def test_predator_head_first_at_prey_earns_positive_shaping_and_crab_walking_less(env1):
    # Prey 3 m ahead on +x. Facing +x and running at it: gap rate ~ -1 m/s, head-first factor ~ 1,
    # shaping ~ 7 (1 + (e^1 - 1)) dt = 0.38. Facing +y (yaw 90 deg) and moving +x: factor ~ 0,
    # shaping ~ 7 dt = 0.14.
    head_first = _shaping_after_one_step(env1, (0.0, 0.0, 0.0), (3.0, 0.0, 0.0), "predator", [1.0, 0, 0])
    crab = _shaping_after_one_step(env1, (0.0, 0.0, np.pi / 2), (3.0, 0.0, 0.0), "predator", [1.0, 0, 0])
    assert head_first > 0 and crab > 0
    assert head_first > crab + 5.0 * DT


def test_prey_moving_away_earns_positive_shaping(env1):
    away = _shaping_after_one_step(env1, (0.0, 0.0, 0.0), (3.0, 0.0, 0.0), "prey", [1.0, 0, 0])
    towards = _shaping_after_one_step(env1, (0.0, 0.0, 0.0), (3.0, 0.0, np.pi), "prey", [-1.0, 0, 0])
    assert away > STANDING_SHAPING > towards > 0


def test_observation_shapes_follow_the_slot_table_and_are_finite(env2):
    cfg = env2.config.observation
    actor_width = observations.width(observations.variant_slots(cfg, "privileged"))
    critic_width = observations.width(observations.critic_slots(cfg))
    # 33 proprio + 2 role + 1 time + 330 history + 3 + 3 + 2 heading + 8 walls + 35 scan = 417.
    assert actor_width == 417 and critic_width == 417 + 1 + 4
    state = env2.reset(jax.random.PRNGKey(3))
    key = jax.random.PRNGKey(4)
    for _ in range(5):
        key, k1, k2 = jax.random.split(key, 3)
        actions = {"predator": jax.random.normal(k1, (2, 12)), "prey": jax.random.normal(k2, (2, 12))}
        state = env2.step(state, actions)
    for role in ("predator", "prey"):
        assert state.obs[role]["actor"].shape == (2, actor_width)
        assert state.obs[role]["critic"].shape == (2, critic_width)
        assert bool(jnp.all(jnp.isfinite(state.obs[role]["actor"])))
        assert bool(jnp.all(jnp.isfinite(state.obs[role]["critic"])))
        assert state.info["final_critic_obs"][role].shape == (2, critic_width)
        for group in ("shaping", "sparse", "regularization"):
            assert state.reward[role][group].shape == (2,)
            assert bool(jnp.all(jnp.isfinite(state.reward[role][group])))
    # Flat ground: the height scan reads zeros.
    scan = observations.slot_offsets(observations.variant_slots(cfg, "privileged"))["height_scan"]
    assert bool(jnp.all(state.obs["predator"]["actor"][:, scan] == 0))


def test_wall_distance_reads_the_arena_walls(env1):
    # Facing +x at x = 2 in a 10 m arena: the wall ahead is 3 m away (3 / 5 = 0.6), behind 7 m
    # (clipped at the 5 m range: 1.0); left and right (rays 2 and 6) 5 m (1.0).
    state = spawn_state(env1, predator=(2.0, 0.0, 0.0), prey=(-2.0, 0.0, 0.0))
    walls = observations.slot_offsets(env1.actor_slots)["wall_distance"]
    w = np.asarray(state.obs["predator"]["actor"][0, walls])
    assert w[0] == pytest.approx(0.6, abs=1e-5)
    assert w[4] == pytest.approx(1.0)
    # Opponent 4 m straight behind, in the yaw frame.
    rel = observations.slot_offsets(env1.actor_slots)["opponent_rel_pos"]
    np.testing.assert_allclose(np.asarray(state.obs["predator"]["actor"][0, rel])[:2], [-4.0, 0.0], atol=1e-5)


def test_same_key_same_trajectory(env2):
    def trajectory():
        state = env2.reset(jax.random.PRNGKey(7))
        key = jax.random.PRNGKey(8)
        qpos = []
        for _ in range(5):
            key, k1, k2 = jax.random.split(key, 3)
            state = env2.step(state, {"predator": jax.random.normal(k1, (2, 12)), "prey": jax.random.normal(k2, (2, 12))})
            qpos.append(np.asarray(state.data.qpos))
        return np.stack(qpos)

    np.testing.assert_array_equal(trajectory(), trajectory())


def test_batched_equals_unbatched(env1, env2):
    spawn2 = {"predator": jnp.array([[-2.0, 1.0, 0.3], [1.0, -3.0, 2.0]]),
              "prey": jnp.array([[2.0, -1.0, -0.5], [-2.5, 2.0, 0.1]])}
    batched = env2.reset(jax.random.PRNGKey(0), spawn=spawn2)
    single = env1.reset(jax.random.PRNGKey(0), spawn={r: spawn2[r][1:] for r in spawn2})
    key = jax.random.PRNGKey(1)
    for _ in range(4):
        key, k1, k2 = jax.random.split(key, 3)
        a = {"predator": jax.random.uniform(k1, (2, 12), minval=-1, maxval=1),
             "prey": jax.random.uniform(k2, (2, 12), minval=-1, maxval=1)}
        batched = env2.step(batched, a)
        single = env1.step(single, {r: a[r][1:] for r in a})
    np.testing.assert_allclose(np.asarray(batched.data.qpos[1]), np.asarray(single.data.qpos[0]), atol=1e-4)
    for role in ("predator", "prey"):
        np.testing.assert_allclose(
            np.asarray(batched.obs[role]["critic"][1]), np.asarray(single.obs[role]["critic"][0]), atol=1e-3
        )
        for group in ("shaping", "regularization"):
            np.testing.assert_allclose(
                float(batched.reward[role][group][1]), float(single.reward[role][group][0]), rtol=1e-3, atol=1e-4
            )


def test_bad_action_shape_is_a_clear_error(env2):
    state = env2.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="expected \\(2, 12\\)"):
        env2.step(state, {"predator": jnp.zeros((3, 12)), "prey": jnp.zeros((2, 12))})


def test_unknown_variant_and_terrain_are_clear_errors():
    from sim import make_env

    with pytest.raises(ValueError, match="observation variant"):
        make_env("flat", obs="lidar_please", num_envs=1)
    with pytest.raises(ValueError, match="unknown terrain"):
        make_env("moon", num_envs=1)
