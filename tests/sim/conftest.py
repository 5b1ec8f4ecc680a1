"""Session-scoped envs: each (num_envs) compiles reset and step once for the whole suite."""

import jax
import jax.numpy as jnp
import pytest

from sim import make_env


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
