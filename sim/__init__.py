"""The predator-prey game every service runs: scene, terrain, env, observations, rewards."""

from sim.env import EnvConfig, PredatorPreyEnv, State, make_env
from sim.outcome import Outcome
from sim.scene import ROLES

__all__ = ["EnvConfig", "Outcome", "PredatorPreyEnv", "ROLES", "State", "make_env"]
