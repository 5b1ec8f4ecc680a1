"""The vision variants: observation split, the estimator's masked loss, its memory across
auto-resets, and finite truncated-BPTT gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim import estimator, make_env
from sim.networks import networks_for, policy_params
from sim.observations import slot_offsets
from sim.rollout import make_rollout
from tests.sim.conftest import SMALL_LIDAR, estimator_batch


@pytest.fixture(scope="module")
def vision_env():
    return make_env("flat", obs="full_vision", num_envs=2, episode_steps=4, lidar=SMALL_LIDAR)


def test_vision_variants_drop_the_privileged_slots():
    widths = {}
    for obs in ("privileged", "partial_vision", "full_vision"):
        env = make_env("flat", obs=obs, num_envs=1, lidar=SMALL_LIDAR)
        names = set(slot_offsets(env.actor_slots))
        widths[obs] = env.obs_size["actor"]
        assert ("opponent_rel_pos" in names) == (obs == "privileged")
        assert ("height_scan" in names) == (obs != "full_vision")
        assert env.obs_size["critic"] == make_env("flat", num_envs=1).obs_size["critic"]  # critic stays privileged
    assert widths["privileged"] - widths["partial_vision"] == 6
    assert widths["partial_vision"] - widths["full_vision"] == 2 + 8 + 35


def test_the_env_carries_lidar_visibility_and_targets(vision_env):
    state = vision_env.reset(jax.random.PRNGKey(0), spawn={"predator": (0.0, 0.0, 0.0), "prey": (2.0, 0.0, 0.0)})
    obs = state.obs["predator"]
    assert obs["lidar"].shape == (2, SMALL_LIDAR.rays) and obs["lidar"].dtype == jnp.uint8
    assert np.all(np.asarray(obs["visible"]) == 1.0)  # the prey stands 2 m straight ahead
    np.testing.assert_allclose(np.asarray(obs["estimator_target"])[:, :3], [[2.0, 0.0, 0.0]] * 2, atol=1e-4)


def test_the_masked_loss_ignores_invisible_steps_and_bptt_gradients_are_finite(vision_env):
    networks = networks_for(vision_env)
    params = networks.init(jax.random.PRNGKey(0))["estimator"]
    cfg, encode = networks.vision.config, networks.vision.encode
    batch = estimator_batch(jax.random.PRNGKey(1))
    loss = lambda p, b: estimator.loss(p, cfg, encode, b)[0]  # noqa: E731
    base = loss(params, batch)
    invisible = batch.visible[..., None] == 0
    moved_hidden = batch._replace(target=jnp.where(invisible, batch.target + 100.0, batch.target))
    moved_seen = batch._replace(target=jnp.where(invisible, batch.target, batch.target + 1.0))
    np.testing.assert_allclose(loss(params, moved_hidden), base, rtol=1e-6)  # invisible targets: no effect
    assert abs(float(loss(params, moved_seen)) - float(base)) > 1e-3
    grads = jax.grad(loss)(params, batch)
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)
    assert sum(float(jnp.sum(jnp.abs(x))) for x in leaves) > 0
    # Truncated BPTT reaches back through the GRU: step 0's input moves the last step's output,
    # except across an episode start (env 0 starts a new episode at step 2: memory zeroed).
    last = lambda history: jnp.sum(estimator.unroll(params, cfg, encode, batch._replace(history=history)).position[-1])  # noqa: E731
    g_history = jax.grad(last)(batch.history)
    assert float(jnp.abs(g_history[0, 1]).sum()) > 0
    assert float(jnp.abs(g_history[0, 0]).sum()) == 0


def test_the_memory_is_written_by_the_policy_and_zeroed_at_an_auto_reset(vision_env):
    env = vision_env
    networks = networks_for(env)
    params = {r: policy_params(networks.init(jax.random.PRNGKey(i))) for i, r in enumerate(("predator", "prey"))}
    rollout = jax.jit(make_rollout(env, networks, horizon=3))
    state = env.reset(jax.random.PRNGKey(0))
    state, traj = rollout(params, state, jax.random.PRNGKey(1))  # 3 of the 4 episode steps
    memory = np.asarray(state.info["memory"]["prey"])
    assert np.all(np.abs(memory).sum(-1) > 0)  # the estimator wrote its GRU state
    assert traj.roles["prey"].actor_obs.shape[-1] == networks.actor_obs_size  # obs + latent + visibility
    np.testing.assert_array_equal(np.asarray(traj.vision["prey"]["memory0"]), 0.0)  # stored window start
    # The env keeps the memory while an episode runs and zeroes it when one ends (step 4 of 4).
    carried = state.replace(info={**state.info, "memory": {r: jnp.ones_like(m) for r, m in state.info["memory"].items()}})
    zero = {r: jnp.zeros((2, 12)) for r in ("predator", "prey")}
    ended = env.step(carried, zero)
    assert float(ended.done.min()) == 1.0
    np.testing.assert_array_equal(np.asarray(ended.info["memory"]["prey"]), 0.0)
    running = env.step(env.reset(jax.random.PRNGKey(5)).replace(info={**carried.info, "step": jnp.zeros(2, jnp.int32)}), zero)
    assert float(running.done.max()) == 0.0
    np.testing.assert_array_equal(np.asarray(running.info["memory"]["prey"]), 1.0)


def test_a_bfloat16_pointnet_tracks_the_float32_one_and_bad_dtypes_are_refused():
    # The same params run the per-point layers in bfloat16 (the GPU's cheaper option): the
    # outputs stay close to float32 and its gradients are float32 and finite.
    cfg32 = estimator.EstimatorConfig()
    cfg16 = estimator.EstimatorConfig(point_dtype="bfloat16")
    params = estimator.init(cfg32, jax.random.PRNGKey(0), SMALL_LIDAR.rays, 10)
    points = jax.random.uniform(jax.random.PRNGKey(1), (3, SMALL_LIDAR.rays, 7), minval=-1.0)
    history = jax.random.normal(jax.random.PRNGKey(2), (3, 10, 33))
    memory = jnp.zeros((3, cfg32.gru))
    out32 = estimator.Estimator(cfg32).apply(params, points, history, memory)
    out16 = estimator.Estimator(cfg16).apply(params, points, history, memory)
    assert out16.latent.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(out16.latent), np.asarray(out32.latent), atol=0.05)
    assert float(jnp.max(jnp.abs(out16.latent - out32.latent))) > 0  # it really ran in bfloat16
    grads = jax.grad(lambda p: jnp.sum(estimator.Estimator(cfg16).apply(p, points, history, memory).position))(params)
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(x.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(x))) for x in leaves)
    with pytest.raises(ValueError, match="point_dtype"):
        estimator.EstimatorConfig(point_dtype="float16")


def test_the_factored_scan_is_the_eq9_points_and_gives_the_same_estimate(vision_env):
    # The env's policy side feeds the PointNet the range codes in factored form (RangeScan):
    # they must be the eq. 9 points, and the factored first layer the same function of them,
    # for the same params, its gradients included.
    lidar = vision_env.lidar
    codes = jax.random.randint(jax.random.PRNGKey(3), (3, SMALL_LIDAR.rays), 0, 256).astype(jnp.uint8)
    scan = lidar.scan_codes(codes)
    points = jax.vmap(lidar.encode_codes)(codes)
    np.testing.assert_allclose(np.asarray(scan.points()), np.asarray(points), atol=1e-6)
    cfg = estimator.EstimatorConfig()
    params = estimator.init(cfg, jax.random.PRNGKey(0), SMALL_LIDAR.rays, 10)
    history = jax.random.normal(jax.random.PRNGKey(2), (3, 10, 33))
    memory = jax.random.normal(jax.random.PRNGKey(4), (3, cfg.gru))
    apply = lambda p, x: estimator.Estimator(cfg).apply(p, x, history, memory)  # noqa: E731
    factored, dense = apply(params, scan), apply(params, points)
    for a, b in zip(factored, dense):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
    g_factored, g_dense = (jax.grad(lambda p, x=x: jnp.sum(apply(p, x).position))(params) for x in (scan, points))
    for a, b in zip(jax.tree_util.tree_leaves(g_factored), jax.tree_util.tree_leaves(g_dense)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-5)


def test_the_pallas_point_kernel_gives_the_xla_estimate_and_gradients(vision_env):
    # [env.estimator] point_kernel = "pallas" runs the per-point chain as one kernel (Pallas's
    # interpreter here, Triton on a GPU): the same params give the same estimate, its gradient is
    # the jnp path's, lanes grouped by vmap (the actor pool's opponent groups) work, and the
    # padding of the 96 rays to the kernel's 128-point block never wins the max.
    import dataclasses

    from sim import point_kernel

    lidar = vision_env.lidar
    codes = jax.random.randint(jax.random.PRNGKey(3), (3, SMALL_LIDAR.rays), 0, 256).astype(jnp.uint8)
    scan = lidar.scan_codes(codes)
    assert SMALL_LIDAR.rays % point_kernel.CHUNK
    xla = estimator.EstimatorConfig()
    pallas = dataclasses.replace(xla, point_kernel="pallas")
    params = estimator.init(xla, jax.random.PRNGKey(0), SMALL_LIDAR.rays, 10)
    assert jax.tree_util.tree_structure(estimator.init(pallas, jax.random.PRNGKey(0), SMALL_LIDAR.rays, 10)) == \
        jax.tree_util.tree_structure(params)
    history = jax.random.normal(jax.random.PRNGKey(2), (3, 10, 33))
    memory = jax.random.normal(jax.random.PRNGKey(4), (3, xla.gru))

    def apply(cfg, p, s=scan):
        return estimator.Estimator(cfg).apply(p, s, history, memory)

    for a, b in zip(apply(pallas, params), apply(xla, params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
    g_pallas, g_xla = (jax.grad(lambda p, c=c: jnp.sum(apply(c, p).position))(params) for c in (pallas, xla))
    for a, b in zip(jax.tree_util.tree_leaves(g_pallas), jax.tree_util.tree_leaves(g_xla)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-5)

    # Two param groups over lane blocks, as rollout.act does with `groups`.
    two = jax.tree_util.tree_map(lambda x: jnp.stack([x, 1.3 * x]), params)
    rho2 = jnp.stack([scan.rho, scan.rho[::-1]])
    grouped = jax.vmap(lambda p, r, c: estimator.Estimator(pallas).apply(
        p, scan._replace(rho=r), history, memory).latent, in_axes=(0, 0, None))(two, rho2, None)
    for g in range(2):
        one = estimator.Estimator(xla).apply(jax.tree_util.tree_map(lambda x, g=g: x[g], two),
                                             scan._replace(rho=rho2[g]), history, memory).latent
        np.testing.assert_allclose(np.asarray(grouped[g]), np.asarray(one), rtol=1e-4, atol=1e-5)

    # The kernel alone over several chunks (300 points: three chunks in a 512-point block).
    rng = np.random.default_rng(0)
    rho = jnp.asarray(rng.uniform(0, 1, (2, 300)), jnp.float32)
    slope, fixed = (jnp.asarray(rng.normal(size=(300, 32)), jnp.float32) for _ in range(2))
    w, b = jnp.asarray(rng.normal(size=(32, 64)) / 6, jnp.float32), jnp.zeros(64, jnp.float32)
    scale, bias = jnp.ones(64, jnp.float32), jnp.zeros(64, jnp.float32)
    out = point_kernel.pooled_points(rho, slope, fixed, w, b, scale, bias, 1e-6)
    ref = point_kernel.reference(rho, slope, fixed, w, b, scale, bias, 1e-6)
    np.testing.assert_allclose(np.asarray(out), np.asarray(ref), rtol=1e-5, atol=1e-5)

    with pytest.raises(ValueError, match="point_kernel"):
        estimator.EstimatorConfig(point_kernel="triton")
    with pytest.raises(ValueError, match="two point_hidden layers"):
        estimator.EstimatorConfig(point_kernel="pallas", point_hidden=(32, 64, 64))
    with pytest.raises(ValueError, match="two point_hidden layers"):
        estimator.EstimatorConfig(point_kernel="pallas", point_dtype="bfloat16")
    with pytest.raises(ValueError, match="power of two"):
        estimator.EstimatorConfig(point_kernel="pallas", point_hidden=(48, 64))
