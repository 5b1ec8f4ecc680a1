"""`[env] impl = "warp"` on a machine without warp-lang (CI): the setting is validated and left out
of the game's name, a missing warp-lang is a clear error, a layout's world-fixed boxes are posed
in the data as the jax path's kinematics poses them (Warp poses such geoms only in make_data),
and the Warp contact decoder reads the same forces as the jax path from the same contacts laid out
as MuJoCo Warp lays them out (one buffer for the batch, unordered, tagged by env). Stepping on Warp itself is checked on the card
(benchmarks/warp_equivalence.py)."""

import types

import jax
import jax.numpy as jnp
import mujoco.mjx.warp
import numpy as np
import pytest

from sim import make_env, warp_backend
from sim.env import EnvConfig
from sim.game_config import WarpConfig
from tests.sim.conftest import spawn_state, with_qvel, zero_actions

TILTED = (0.9659258, 0.0, 0.258819, 0.0)  # 30 deg about y


def test_impl_is_validated_and_is_not_part_of_the_game():
    with pytest.raises(ValueError, match="impl must be one of jax, warp"):
        EnvConfig(impl="cuda")
    with pytest.raises(ValueError, match="contacts_per_env"):
        WarpConfig(contacts_per_env=0)
    assert EnvConfig(impl="warp", warp=WarpConfig(contacts_per_env=8)).sim_version == EnvConfig().sim_version
    assert EnvConfig(episode_steps=999).sim_version != EnvConfig().sim_version


def test_a_checkpoint_names_its_game_and_not_its_implementation():
    from services.common.config import EnvSection

    section = EnvSection.of_checkpoint({"env": {"impl": "warp", "warp": {"contacts_per_env": 8}, "episode_steps": 500}})
    assert (section.impl, section.warp, section.episode_steps) == ("jax", WarpConfig(), 500)


def test_warp_without_warp_lang_says_what_to_install(monkeypatch):
    monkeypatch.setattr(mujoco.mjx.warp, "WARP_INSTALLED", False)
    with pytest.raises(RuntimeError, match=r'needs warp-lang.*pip install -e "\.\[warp\]"'):
        make_env("flat", num_envs=1, impl="warp")


def _as_warp_buffer(data, padding=5, seed=0):
    """The jax implementation's per-env contacts [B, ncon] as MuJoCo Warp's batch buffer: one
    flat list in shuffled order, each entry tagged with its env, then `padding` stale entries
    past nacon (which must be ignored); constraint rows stay per env."""
    c = data._impl.contact
    batch, ncon = c.geom.shape[:2]
    order = np.random.default_rng(seed).permutation(batch * ncon)

    def flat(x, fill):
        x = np.asarray(x).reshape(batch * ncon, *np.shape(x)[2:])[order]
        stale = np.full((padding, *x.shape[1:]), fill, x.dtype)
        return jnp.asarray(np.concatenate([x, stale]))

    def per_env(x):  # the jax implementation's contact layout (dim, rows) is the same in every env
        return np.broadcast_to(np.asarray(x), (batch, ncon))

    world = per_env(np.arange(batch)[:, None])
    address = per_env(c.efc_address)[..., None] + np.array([0, -1, -1, -1])  # Warp: [naconmax, 4]
    impl = types.SimpleNamespace(
        contact__geom=flat(c.geom, 0), contact__worldid=flat(world, 0), contact__dim=flat(per_env(c.dim), 3),
        contact__efc_address=flat(address, 0),
        contact__friction=flat(c.friction, 1.0), contact__dist=flat(c.dist, -1.0),
        contact__includemargin=flat(c.includemargin, 0.0), nacon=jnp.array([batch * ncon]),
        efc__force=data._impl.efc_force)
    return types.SimpleNamespace(_impl=impl)


def test_the_warp_contact_decoder_reads_the_jax_paths_forces(env2):
    # Env 0's predator runs into the east wall (a frictionless obstacle contact); env 1's runs
    # across the open floor. Every robot stands on four feet (pyramidal friction contacts).
    spawn = {"predator": jnp.array([[4.6, 0.0, 0.0], [-1.0, 1.0, 0.0]]), "prey": jnp.array([-2.0, 0.0, 0.0])}
    state = with_qvel(env2, spawn_state(env2, **spawn), "predator", (2.0, 0.0, 0.0))
    for _ in range(25):
        state = env2.step(state, zero_actions(env2))
        if float(state.metrics["collided/predator"][0]) == 1.0:
            break
    assert np.asarray(state.metrics["collided/predator"]).tolist() == [1.0, 0.0]
    expected = [np.asarray(x) for x in jax.jit(env2._geom_contact_forces)(state.data)]
    got = [np.asarray(x) for x in warp_backend.geom_contact_forces(
        _as_warp_buffer(state.data), env2.mj_model.ngeom, env2._obstacle_geoms)]
    for name, e, g in zip(("normal", "tangential", "from obstacles"), expected, got):
        np.testing.assert_allclose(g, e, rtol=1e-5, atol=1e-4, err_msg=name)
    normal, tangential, obstacle = expected
    feet = env2.ids.prey.foot_geoms
    assert (normal[:, feet] > 1.0).all() and (tangential[:, feet] >= 0).all()
    assert obstacle[0].sum() > 1.0 and obstacle[1].sum() == 0.0


def test_placing_a_layout_poses_its_boxes_as_kinematics_does(cenv2):
    env = cenv2
    layout = env.terrain.custom_layout([((1.0, 0.5, 0.2), TILTED, (0.3, 0.4, 0.2)),
                                        ((-2.0, 1.0, 0.1), (1.0, 0.0, 0.0, 0.0), (0.5, 0.1, 0.1))],
                                       zone=(2.0, -4.0, 3.5, -3.0))
    state = env.reset(jax.random.PRNGKey(0), layout=layout)  # the jax path: kinematics of apply(model)
    placed = jax.jit(jax.vmap(env.terrain.place, in_axes=(0, None)))(
        jax.vmap(lambda _: env._data_template)(jnp.arange(2)), layout)
    geoms = np.append(env.terrain.box_geoms, env.terrain.zone_geom)
    np.testing.assert_allclose(np.asarray(placed.geom_xpos)[:, geoms], np.asarray(state.data.geom_xpos)[:, geoms],
                               atol=1e-6)
    np.testing.assert_allclose(np.asarray(placed.geom_xmat)[:, env.terrain.box_geoms],
                               np.asarray(state.data.geom_xmat)[:, env.terrain.box_geoms], atol=1e-6)
    assert np.asarray(placed.geom_xpos)[0, env.terrain.box_geoms[0]].tolist() == pytest.approx([1.0, 0.5, 0.2])
