"""Session-scoped envs: each (num_envs) compiles reset and step once for the whole suite."""

import jax
import jax.numpy as jnp
import pytest

from sim import estimator, make_env
from sim.lidar import LidarConfig


@pytest.fixture(scope="session")
def env1():
    return make_env("flat", obs="privileged", num_envs=1)


@pytest.fixture(scope="session")
def env2():
    return make_env("flat", obs="privileged", num_envs=2)


def zero_actions(env):
    z = jnp.zeros((env.num_envs, env.action_size))
    return {"predator": z, "prey": z}


def spawn_state(env, predator, prey, key=0):
    """A reset with both robots placed at (x, y, yaw)."""
    return env.reset(jax.random.PRNGKey(key), spawn={"predator": predator, "prey": prey})


def with_qvel(env, state, role, lin_vel_world):
    """Sets one robot's base linear velocity (world frame) in every env."""
    r = env.ids.robot(role)
    qvel = state.data.qvel.at[:, r.root_qvel : r.root_qvel + 3].set(jnp.asarray(lin_vel_world))
    return state.replace(data=state.data.replace(qvel=qvel))


SMALL_BANK = dict(levels=3, layouts_per_level=6, spawn_pairs=8)


@pytest.fixture(scope="session")
def cenv2():
    """A two-env constrained env on a small layout bank (3 levels x 6 layouts)."""
    from sim.terrain import ConstrainedConfig

    return make_env("constrained", obs="privileged", num_envs=2, difficulty=1.0,
                    constrained=ConstrainedConfig(**SMALL_BANK))


SMALL_LIDAR = LidarConfig(beams=4, azimuths=24, min_elevation_rad=-0.1047, max_elevation_rad=0.0524)  # -6 .. +3 deg


def estimator_batch(key, t=4, b=3, k=SMALL_LIDAR.rays, h=10, g=estimator.EstimatorConfig().gru, all_visible=False):
    """A random estimator window: T steps of B envs, env 0 starting a new episode at step 2;
    the opponent visible at random steps, or at every step with `all_visible`."""
    ks = jax.random.split(key, 4)
    visible = jnp.ones((t, b)) if all_visible else (jax.random.uniform(ks[2], (t, b)) > 0.5).astype(jnp.float32)
    return estimator.EstimatorBatch(
        lidar=jax.random.randint(ks[0], (t, b, k), 0, 256).astype(jnp.uint8),
        history=jax.random.normal(ks[1], (t, b, h, 33)),
        visible=visible,
        target=jax.random.normal(ks[3], (t, b, 6)),
        starts=jnp.zeros((t, b)).at[2, 0].set(1.0),
        memory0=jnp.zeros((b, g)),
    )
