"""The constrained terrain family: layouts, per-env geometry, terrain observations, the safe
zone and the curriculum."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import Outcome, make_env
from sim.curriculum import Curriculum
from sim.terrain.config import CurriculumConfig
from sim.observations import slot_offsets
from sim.terrain import ConstrainedConfig, generate_layout
from sim.terrain import constrained as C
from tests.sim.conftest import SMALL_BANK

IDENTITY = (1.0, 0.0, 0.0, 0.0)
FAR = (-3.5, 3.5, 0.0)  # a spawn out of the way of the scene under test


def _layouts(env, *per_env):
    """Stacks one custom layout per env."""
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *per_env)


def _slot(env, state, role, name, which="actor"):
    slots = env.actor_slots if which == "actor" else env.critic_slots
    return np.asarray(state.obs[role][which][:, slot_offsets(slots)[name]])


def test_same_seed_and_difficulty_give_the_same_layout():
    a, b = generate_layout(7, 0.6), generate_layout(7, 0.6)
    for field in ("centre", "quat", "half", "kind", "zone", "spawns"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.allclose(a.centre, generate_layout(8, 0.6).centre)
    assert not np.allclose(a.half, generate_layout(7, 0.5).half)
    with pytest.raises(ValueError, match="difficulty"):
        generate_layout(7, 1.5)


def test_envs_in_one_batch_get_different_layouts_and_physics_sees_them():
    env = make_env("constrained", num_envs=12, difficulty=1.0, constrained=ConstrainedConfig(**SMALL_BANK))
    state = env.reset(jax.random.PRNGKey(3))
    picks = {(int(l), int(i)) for l, i in zip(state.info["layout"]["level"], state.info["layout"]["index"])}
    assert len(picks) >= 4
    # The physics data (kinematics of the per-env model) has each env's own box positions.
    xpos = np.asarray(state.data.geom_xpos[:, env.terrain.box_geoms])
    np.testing.assert_allclose(xpos, np.asarray(state.info["layout"]["centre"]), atol=1e-5)
    assert len({tuple(np.round(x[0], 4)) for x in xpos}) >= 4


def test_a_robot_pushed_into_a_wall_is_stopped_by_it(cenv2):
    env = cenv2
    wall_x, half_thickness = 1.0, 0.06
    wall = env.terrain.custom_layout([((wall_x, 0.0, 0.3), IDENTITY, (half_thickness, 1.0, 0.3))])
    open_floor = env.terrain.custom_layout([])
    state = env.reset(jax.random.PRNGKey(0), spawn={"predator": FAR, "prey": (0.0, 0.0, 0.0)},
                      layout=_layouts(env, wall, open_floor))
    prey = env.ids.robot("prey")
    zero = jnp.zeros((2, 12))
    max_x = np.full(2, -np.inf)
    for _ in range(40):
        # A kinematic shove: the base's velocity is re-imposed every step, its spin zeroed (a
        # lasting push on the base alone would pitch the robot over its sticking feet).
        qvel = state.data.qvel.at[:, prey.root_qvel : prey.root_qvel + 6].set(jnp.array([2.0, 0, 0, 0, 0, 0]))
        state = state.replace(data=state.data.replace(qvel=qvel))
        state = env.step(state, {"predator": zero, "prey": zero})
        assert not bool(state.done[0]), "the prey fell or the episode ended against the wall"
        max_x = np.maximum(max_x, np.asarray(state.data.qpos[:, prey.root_qpos]))
    trunk_front = 0.1881
    assert max_x[0] + trunk_front < wall_x - half_thickness + 0.05  # stopped at the wall face
    assert max_x[1] > wall_x + 0.5  # the same push with no wall goes through (env 1)


def test_height_scan_reads_a_platform(cenv2):
    env = cenv2
    top = 0.2
    platform = env.terrain.custom_layout([((1.0, 0.0, top / 2), IDENTITY, (0.45, 0.6, top / 2))])
    # env 0: beside the platform, facing it; env 1: standing on it.
    state = env.reset(jax.random.PRNGKey(0),
                      spawn={"predator": FAR, "prey": jnp.array([[0.3, 0.0, 0.0], [1.0, 0.0, 0.0]])},
                      layout=platform)
    scan = _slot(env, state, "prey", "height_scan").reshape(2, 7, 5)  # x-major: [forward, lateral]
    forward = np.array(env.config.observation.height_scan_x_m)
    over = (0.3 + forward >= 0.55) & (0.3 + forward <= 1.45)
    np.testing.assert_allclose(scan[0][over], top, atol=1e-5)
    np.testing.assert_allclose(scan[0][~over], 0.0, atol=1e-5)
    on = np.abs(forward) <= 0.45
    np.testing.assert_allclose(scan[1][on], 0.0, atol=1e-5)
    np.testing.assert_allclose(scan[1][~on], -top, atol=1e-5)
    base_height = _slot(env, state, "prey", "base_height", which="critic")[:, 0]
    np.testing.assert_allclose(base_height, 0.297, atol=1e-3)  # spawned on top of the platform too
    # A tilted box: the height follows its slope.
    ramp = C._ramp(2.0, 0.0, 0.0, 0.3, 1.0, 0.35)
    layout = env.terrain.custom_layout([ramp[1:]])
    xs = jnp.array([[1.25, 0.0], [1.5, 0.0], [1.75, 0.0], [2.5, 0.0]])
    np.testing.assert_allclose(env.terrain.height(layout, xs), [0.075, 0.15, 0.225, 0.0], atol=1e-4)


def test_wall_rays_read_a_wall_at_a_known_distance(cenv2):
    env = cenv2
    wall = env.terrain.custom_layout([((2.0, 0.0, 0.3), IDENTITY, (0.06, 1.0, 0.3)),
                                      ((0.0, -2.5, 0.3), IDENTITY, (1.0, 0.06, 0.3))])
    state = env.reset(jax.random.PRNGKey(0),
                      spawn={"predator": FAR, "prey": jnp.array([[0.0, 0.0, 0.0], [0.0, 0.0, -math.pi / 2]])},
                      layout=wall)
    rays = _slot(env, state, "prey", "wall_distance") * env.config.observation.wall_ray_range_m
    # Ray 0 is straight ahead, rays go counter-clockwise in 8 steps of 45 deg.
    np.testing.assert_allclose(rays[0, 0], 1.94, atol=1e-4)  # facing +x: the wall face at 1.94 m
    np.testing.assert_allclose(rays[0, 6], 2.44, atol=1e-4)  # to the right (-y): the second wall
    np.testing.assert_allclose(rays[0, 4], 5.0, atol=1e-4)  # behind: the arena wall at x = -5
    np.testing.assert_allclose(rays[1, 0], 2.44, atol=1e-4)  # facing -y: the second wall ahead
    np.testing.assert_allclose(rays[1, 2], 1.94, atol=1e-4)  # its left is +x


def test_difficulty_zero_is_flat_like_and_one_is_the_hardest():
    def summary(d):
        walls, slopes, tops = [], [], []
        for seed in range(8):
            lay = generate_layout(seed, d)
            live = lay.kind != C.PARKED
            top = lay.centre[:, 2] + lay.half[:, 2]
            tops.append(top[live].max())
            walls.append(top[np.isin(lay.kind, (C.WALL, C.FENCE))].max())
            rot = np.array([np.asarray(jax.device_get(_rot(q))) for q in lay.quat[lay.kind == C.RAMP]])
            slopes.append(np.degrees(np.arccos(np.clip(rot[:, 2, 2], -1, 1))).max())
        return max(walls), max(slopes), max(tops)

    def _rot(q):
        from sim.geometry import quat_to_mat
        return quat_to_mat(jnp.asarray(q))

    w0, s0, t0 = summary(0.0)
    w5, s5, _ = summary(0.5)
    w1, s1, _ = summary(1.0)
    assert t0 <= 0.05 and s0 < 3.0  # difficulty 0: curbs and near-flat ramps
    assert w0 < w5 < w1 <= 0.6 + 1e-6 and w1 > 0.45
    assert s0 < s5 < s1 and s1 > 15.0


def test_spawns_are_clear_separated_and_the_reachability_check_can_fail():
    cfg = ConstrainedConfig()
    for seed in range(6):
        lay = generate_layout(seed, 1.0, cfg)
        zone_centre = (lay.zone[:2] + lay.zone[2:]) / 2
        pred, prey = lay.spawns[:, 0, :2], lay.spawns[:, 1, :2]
        assert np.all(np.linalg.norm(pred - prey, axis=-1) >= cfg.spawn_min_separation_m)
        assert np.all(np.linalg.norm(prey - zone_centre, axis=-1) >= cfg.prey_min_zone_distance_m)
    # A safe zone sealed on both inner sides (no entrance) is unreachable: the check rejects it.
    rng = np.random.default_rng(0)
    half, s, t = 5.0, cfg.safe_zone_side_m, C.WALL_HALF_THICKNESS_M
    zone = np.array([half - s, half - s, half, half])
    sealed = [C._upright(C.FENCE, half - s - t, half - (s + 2 * t) / 2, 0.5, t, (s + 2 * t) / 2),
              C._upright(C.FENCE, half - s / 2, half - s - t, 0.5, s / 2, t)]
    assert C._spawns(rng, sealed, zone, cfg, half) is None
    opened = [sealed[0], C._upright(C.FENCE, half - 0.3, half - s - t, 0.5, 0.3, t)]
    assert C._spawns(rng, opened, zone, cfg, half) is not None


def test_safe_zone_ends_the_episode_and_pays_the_prey(cenv2):
    env = cenv2
    zone = (3.6, 3.6, 5.0, 5.0)
    layout = env.terrain.custom_layout([], zone=zone)
    state = env.reset(jax.random.PRNGKey(0),
                      spawn={"predator": (-3.0, -3.0, 0.0), "prey": jnp.array([[4.3, 4.3, 0.0], [3.2, 4.3, 0.0]])},
                      layout=layout)
    zero = jnp.zeros((2, 12))
    out = env.step(state, {"predator": zero, "prey": zero})
    assert int(out.outcome[0]) == Outcome.SAFE_ZONE and float(out.done[0]) == 1.0
    assert int(out.outcome[1]) == Outcome.NONE  # 0.4 m outside the zone
    sparse = float(out.reward["prey"]["sparse"][0])
    np.testing.assert_allclose(sparse, 1000.0 * env.ctrl_dt_s, rtol=1e-5)  # Appendix B, x dt
    assert float(out.reward["predator"]["sparse"][0]) == 0.0  # no predator penalty in the table
    # The observations never reveal the zone: moving it changes no actor input.
    moved = env.reset(jax.random.PRNGKey(0), spawn={"predator": (-3.0, -3.0, 0.0), "prey": (3.2, 4.3, 0.0)},
                      layout=env.terrain.custom_layout([], zone=(-5.0, -5.0, -3.6, -3.6)))
    np.testing.assert_array_equal(np.asarray(moved.obs["prey"]["actor"][1]), np.asarray(state.obs["prey"]["actor"][1]))


def test_resets_draw_layouts_under_the_level_cap(cenv2):
    env = cenv2
    state = env.reset(jax.random.PRNGKey(1), level_cap=0)
    assert np.all(np.asarray(state.info["layout"]["level"]) == 0)
    levels = []
    for k in range(6):
        s = env.reset(jax.random.PRNGKey(10 + k), level_cap=2)
        levels += np.asarray(s.info["layout"]["level"]).tolist()
    assert max(levels) == 2 and min(levels) >= 0
    s = env.set_level_cap(state, 1)
    assert np.all(np.asarray(s.info["level_cap"]) == 1)


def _stats(episodes, falls, prey_wins, speed):
    decided = episodes - falls
    return {"cap/episodes/pred_fell": falls, "cap/episodes/timeout": prey_wins,
            "cap/episodes/caught": decided - prey_wins, "cap/steps": 100.0 * episodes,
            "cap/reward/predator/shaping": speed, "cap/reward/prey/shaping": speed}


def test_the_curriculum_promotes_on_its_thresholds_and_never_demotes():
    cfg = CurriculumConfig(min_episodes=100, min_locomotion_success=0.8, min_prey_win_rate=0.2,
                           max_prey_win_rate=0.9, min_speed_reward=0.01)
    cur = Curriculum(cfg, num_levels=4)
    assert not cur.observe(_stats(50, 0, 25, 0.1))  # too few episodes yet
    assert cur.observe(_stats(50, 0, 25, 0.1)) and cur.level == 1
    assert not cur.observe(_stats(100, 40, 30, 0.1)) and cur.level == 1  # falls too often
    assert not cur.observe(_stats(100, 0, 99, 0.1)) and cur.level == 1  # prey always wins
    assert not cur.observe(_stats(100, 0, 50, 0.0)) and cur.level == 1  # nobody runs
    for _ in range(10):  # a disastrous stretch: still never below 1
        cur.observe(_stats(100, 100, 0, -1.0))
        assert cur.level == 1
    assert cur.observe(_stats(100, 5, 50, 0.05)) and cur.level == 2
    cur.load_state_dict({"level": 0, "promotions": 1})  # an older checkpoint cannot demote
    assert cur.level == 2
    for _ in range(5):
        cur.observe(_stats(100, 0, 50, 0.1))
    assert cur.level == 3  # the top level, and it stays there
    restored = Curriculum(cfg, num_levels=4)
    restored.load_state_dict(cur.state_dict())
    assert restored.level == 3
