"""The predator-prey game every service runs: scene, terrain, env, observations, rewards."""

# Bumped whenever the game's rules, observations or rewards change: results carry it, so a
# league never mixes outcomes of different games.
SIM_VERSION = "pounce-sim-1"

_LAZY = {
    "EnvConfig": "sim.env", "PredatorPreyEnv": "sim.env", "State": "sim.env", "make_env": "sim.env",
    "Outcome": "sim.outcome", "ROLES": "sim.scene",
}


def __getattr__(name):
    # Lazy, so that settings modules (sim.terrain.config) import without JAX or MuJoCo.
    if name in _LAZY:
        return getattr(__import__(_LAZY[name], fromlist=[name]), name)
    raise AttributeError(f"module 'sim' has no attribute {name!r}")


__all__ = ["SIM_VERSION", "EnvConfig", "Outcome", "PredatorPreyEnv", "ROLES", "State", "make_env"]
