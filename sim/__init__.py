"""The predator-prey game every service runs: scene, terrain, env, observations, rewards."""

from sim.env import EnvConfig, PredatorPreyEnv, State, make_env
from sim.outcome import Outcome
from sim.scene import ROLES

# Bumped whenever the game's rules, observations or rewards change: results carry it, so a
# league never mixes outcomes of different games.
SIM_VERSION = "pounce-sim-1"

__all__ = ["SIM_VERSION", "EnvConfig", "Outcome", "PredatorPreyEnv", "ROLES", "State", "make_env"]
