"""Env states over 40 steps of random actions, on flat and constrained terrain with collision
termination, as an .npz: run it on two commits and compare the files (a restructuring must keep
them equal).

    JAX_PLATFORMS=cpu python benchmarks/env_states.py /tmp/after.npz
"""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from sim import make_env  # noqa: E402

out = {}
for terrain in ("flat", "constrained"):
    kw = {}
    if terrain == "constrained":
        from sim.terrain import ConstrainedConfig
        kw = dict(difficulty=1.0, constrained=ConstrainedConfig(levels=3, layouts_per_level=6, spawn_pairs=8))
    env = make_env(terrain, obs="privileged", num_envs=3, episode_steps=30, collision_termination=True, **kw)
    state = env.reset(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    key = jax.random.PRNGKey(1)
    for t in range(40):
        key, k1, k2 = jax.random.split(key, 3)
        state = step(state, {"predator": jax.random.normal(k1, (3, 12)), "prey": jax.random.normal(k2, (3, 12))})
        if t % 5 == 4:
            leaves = jax.tree_util.tree_leaves_with_path((state.obs, state.reward, state.done, state.outcome, state.metrics, state.info))
            for p, v in leaves:
                out[f"{terrain}/{t}/{jax.tree_util.keystr(p)}"] = np.asarray(v)
np.savez(sys.argv[1], **out)
print(len(out))
