"""Terrain families: what observations, spawns, falls and the safe zone ask about the world.

A terrain answers, per env and in pure jnp, from that env's `layout` (a pytree the env state
carries): the ground height under planar points (the height scan), the distance along
horizontal rays to the nearest wall (the wall-distance features), whether a point is in the
safe zone, where the robots spawn, and which model fields hold the layout's geometry. The env
never special-cases a terrain:

    layout = terrain.sample_layout(key, level_cap)     # at every reset
    model  = terrain.apply(mjx_model, layout)          # per-env geometry for mjx.step
    data   = terrain.place(data, layout)               # its world-fixed geoms' poses (MuJoCo Warp)
    terrain.height(layout, xy); terrain.wall_distance(layout, origin, dirs, r)
    terrain.in_safe_zone(layout, xy); terrain.sample_spawn(key, layout)

Every layout carries its difficulty `level` (0 .. num_levels - 1); `level_cap` is where the
curriculum has got to (sim/curriculum.py).
"""

from sim.terrain.config import ConstrainedConfig

_LAZY = {
    "ConstrainedTerrain": ("sim.terrain.constrained", "ConstrainedTerrain"),
    "generate_layout": ("sim.terrain.constrained", "generate_layout"),
    "FlatTerrain": ("sim.terrain.flat", "FlatTerrain"),
}


def __getattr__(name):
    # The families import JAX; settings (ConstrainedConfig) must stay importable without it.
    if name == "TERRAINS":
        from sim.terrain.constrained import ConstrainedTerrain
        from sim.terrain.flat import FlatTerrain

        return {"flat": FlatTerrain, "constrained": ConstrainedTerrain}
    if name in _LAZY:
        module, attr = _LAZY[name]
        return getattr(__import__(module, fromlist=[attr]), attr)
    raise AttributeError(f"module 'sim.terrain' has no attribute {name!r}")


__all__ = ["TERRAINS", "ConstrainedConfig", "ConstrainedTerrain", "FlatTerrain", "generate_layout"]
