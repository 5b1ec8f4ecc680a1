"""The analytic LiDAR against mjx.ray, gaps, visibility and the eq. 9 encoding."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim.geometry import quat_to_mat
from sim.lidar import Lidar, LidarConfig, ray_angles, ray_directions, scan_world_directions, visible_geoms
from sim.mjx_import import mjx

IDENTITY = (1.0, 0.0, 0.0, 0.0)
CFG = LidarConfig()


@pytest.fixture(scope="module")
def lidar(cenv2):
    env = cenv2
    model, ids = env.mj_model, env.ids
    planes = [ids.floor_geom, *ids.wall_geoms]
    opponent = {"predator": visible_geoms(model, ids.prey.body_ids), "prey": visible_geoms(model, ids.predator.body_ids)}
    return Lidar(CFG, model, planes, opponent)


@pytest.fixture(scope="module")
def reference(cenv2):
    """mjx.ray over every ray of one agent: (distance [K] with misses at range_m, geom [K])."""
    env = cenv2

    casts = {}

    def _cast(model, data, origin, directions, excluded):
        def one(d):
            return mjx.ray(model, data, origin, d, geomgroup=(1, 1, 0, 1, 1, 1), bodyexclude=excluded)

        dist, geom = jax.vmap(one)(directions)
        miss = (dist < 0) | (dist > CFG.range_m)
        return jnp.where(miss, CFG.range_m, dist), jnp.where(miss, -1, geom)

    def run(state, env_index, role):
        layout = jax.tree_util.tree_map(lambda x: x[env_index], state.info["layout"])
        data = jax.tree_util.tree_map(lambda x: x[env_index], state.data)
        model = env.terrain.apply(env.model, layout)
        r = env.ids.robot(role)
        base = data.qpos[r.root_qpos : r.root_qpos + 3]
        yaw = _yaw(data.qpos[r.root_qpos + 3 : r.root_qpos + 7])
        offset = jnp.array([math.cos(yaw) * CFG.sensor_offset_m[0], math.sin(yaw) * CFG.sensor_offset_m[0],
                            CFG.sensor_offset_m[2]])
        excluded = tuple(int(b) for b in r.body_ids)
        fn = casts.setdefault(role, jax.jit(lambda m, d, o, v: _cast(m, d, o, v, excluded)))
        return fn(model, data, base + offset, scan_world_directions(CFG, yaw))

    return run


def _yaw(q):
    w, x, y, z = (float(v) for v in q)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _scan(lidar, env, state, env_index, role):
    layout = jax.tree_util.tree_map(lambda x: x[env_index], state.info["layout"])
    data = jax.tree_util.tree_map(lambda x: x[env_index], state.data)
    r = env.ids.robot(role)
    base = data.qpos[r.root_qpos : r.root_qpos + 3]
    yaw = jnp.asarray(_yaw(data.qpos[r.root_qpos + 3 : r.root_qpos + 7]))
    boxes = (layout["centre"], quat_to_mat(layout["quat"]), layout["half"])
    return jax.jit(lidar.scan, static_argnums=0)(role, base, yaw, data.geom_xpos, data.geom_xmat, boxes)


def test_analytic_lidar_equals_mjx_ray_on_random_scenes(cenv2, lidar, reference):
    env = cenv2
    opponent_geoms = {role: set(np.concatenate([g.boxes, g.capsules, g.spheres]).tolist())
                      for role, g in lidar.opponent.items()}
    rng = np.random.default_rng(0)
    opponent_hits = 0
    for trial in range(3):
        pred = rng.uniform(-3.5, 3.5, 2)
        heading = rng.uniform(-math.pi, math.pi)
        prey = np.clip(pred + rng.uniform(1.0, 3.0) * np.array([math.cos(heading), math.sin(heading)]), -4.3, 4.3)
        state = env.reset(jax.random.PRNGKey(trial), level_cap=2, spawn={
            "predator": (*pred, rng.uniform(-math.pi, math.pi)), "prey": (*prey, rng.uniform(-math.pi, math.pi))})
        for role in ("predator", "prey"):
            distance, hit_opponent = (np.asarray(x) for x in _scan(lidar, env, state, 0, role))
            ref_distance, ref_geom = (np.asarray(x) for x in reference(state, 0, role))
            np.testing.assert_array_equal(distance < CFG.range_m, ref_distance < CFG.range_m)
            # Within 1e-4 m, but for rays grazing a capsule or sphere: there float32 rounding of the
            # near-zero discriminant moves the root by up to ~sqrt(eps) * |m| (both casts are f32).
            error = np.abs(distance - ref_distance)
            assert np.mean(error <= 1e-4) >= 0.999 and error.max() <= 1e-3, (trial, role, error.max())
            ref_opponent = np.isin(ref_geom, list(opponent_geoms[role]))
            # Same first hit on the opponent, except where it ties with a static geom to 1e-4 m.
            mismatch = hit_opponent != ref_opponent
            assert mismatch.sum() <= 2, (trial, role, np.flatnonzero(mismatch))
            opponent_hits += int(hit_opponent.sum())
            assert bool(hit_opponent.any()) == bool(ref_opponent.any())
    assert opponent_hits > 0  # the scenes did put the opponent in view
    # The terrain was in these scans: some first hits are terrain boxes.


def test_rays_through_a_gap_miss_and_a_hidden_opponent_is_invisible(cenv2, lidar):
    env = cenv2
    # Two tall walls at x = 2 with a 0.6 m gap around y = 0; the prey stands 1.5 m behind it.
    walls = env.terrain.custom_layout([((2.0, 0.8, 0.5), IDENTITY, (0.06, 0.5, 0.5)),
                                       ((2.0, -0.8, 0.5), IDENTITY, (0.06, 0.5, 0.5))])
    solid = env.terrain.custom_layout([((2.0, 0.0, 0.5), IDENTITY, (0.06, 1.3, 0.5))])
    state = env.reset(jax.random.PRNGKey(0), spawn={"predator": (-0.28, 0.0, 0.0), "prey": (3.5, 0.0, 0.0)},
                      layout=jax.tree_util.tree_map(lambda *x: jnp.stack(x), walls, solid))
    az, el = ray_angles(CFG)
    level = np.argmin(np.abs(np.unique(el)))  # the beam nearest horizontal
    beam = (el == np.unique(el)[level])
    ahead = beam & (np.abs(az) < 1e-6)
    wide = beam & (np.abs(np.degrees(az) - 20) < 0.5)
    d_gap, seen_gap = (np.asarray(x) for x in _scan(lidar, env, state, 0, "predator"))
    d_solid, seen_solid = (np.asarray(x) for x in _scan(lidar, env, state, 1, "predator"))
    assert d_gap[ahead][0] > 3.0  # through the gap: past the walls (to the prey or beyond)
    np.testing.assert_allclose(d_solid[ahead][0], 1.94 / math.cos(el[ahead][0]), atol=1e-3)  # the wall face
    assert d_gap[wide][0] < 2.2  # 20 deg off: the wall beside the gap
    assert seen_gap.any() and not seen_solid.any()  # visible through the gap, hidden by the wall


def test_the_encoding_is_eq_9(lidar):
    distance = jnp.linspace(0.5, CFG.range_m, CFG.rays)
    points = np.asarray(lidar.encode(distance))
    u = ray_directions(CFG)
    az, el = ray_angles(CFG)
    rho = np.asarray(distance) / CFG.range_m
    np.testing.assert_allclose(points[:, :3], rho[:, None] * u, atol=1e-6)
    np.testing.assert_allclose(points[:, 3], rho, atol=1e-6)
    np.testing.assert_allclose(points[:, 4], np.sin(az), atol=1e-6)
    np.testing.assert_allclose(points[:, 5], np.cos(az), atol=1e-6)
    np.testing.assert_allclose(points[:, 6], el, atol=1e-6)
    assert points.shape == (3600, 7) and np.isclose(np.degrees(el.min()), -15, atol=0.01)
