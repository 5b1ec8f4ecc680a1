"""The learner service's updates on fixed synthetic trajectories, as an .npz: three updates of
a privileged prey learner, every param leaf and metric after each. Run it on two commits and
compare the files (a restructuring of the learner must keep them equal).

    JAX_PLATFORMS=cpu python benchmarks/learner_states.py /tmp/after.npz

Works on commits before `Learner.step` (the update was `Learner._update(state, opt, c, v, key)`
with the key split by the serving loop) and after it (`step(TrainState, batch)`).
"""
import pathlib
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

import jax  # noqa: E402
import numpy as np  # noqa: E402

from services.learner import service  # noqa: E402
from sim import compact  # noqa: E402

T, B = 8, 4
learner = service.Learner(service.load_learner_file(None, {
    "learner.max_truncated": 8, "ppo.minibatches": 2, "ppo.epochs": 2,
    "learner.checkpoint_dir": tempfile.mkdtemp()}), "prey")
F, H = learner.layout.num_features, learner.layout.history_len
r = np.random.default_rng(0)


def trajectory():
    return compact.CompactTrajectory(
        features=r.normal(size=(T, B, F)).astype(np.float16), history0=r.normal(size=(B, H - 1, 33)).astype(np.float16),
        action=r.normal(size=(T, B, 12)).astype(np.float16), log_prob=(r.normal(size=(T, B)) - 15).astype(np.float32),
        reward=r.normal(size=(T, B, 3)).astype(np.float16), flags=np.where(r.random((T, B)) < 0.1, 1, 0).astype(np.uint8),
        bootstrap_features=r.normal(size=(B, F)).astype(np.float16),
        truncated_index=np.array([5, 17] + [-1] * 6, np.int32), truncated_features=r.normal(size=(8, F)).astype(np.float16))


ppo_state, _ = learner.initial_state()
key = jax.random.fold_in(jax.random.PRNGKey(learner.cfg.seed), int(ppo_state.update_step))  # as serve starts
out = {}
if hasattr(learner, "step"):
    state = service.TrainState(ppo_state, {}, key)
    for u in range(3):
        state, metrics = learner.step(state, (trajectory(), None))
        params = state.ppo.params
        for name, v in metrics.items():
            out[f"{u}/metric/{name}"] = np.asarray(v)
        for p, v in jax.tree_util.tree_leaves_with_path(params):
            out[f"{u}/params{jax.tree_util.keystr(p)}"] = np.asarray(v)
else:
    state = ppo_state
    for u in range(3):
        key, k = jax.random.split(key)
        state, _, metrics = learner._update(state, {}, trajectory(), None, k)
        for name, v in metrics.items():
            out[f"{u}/metric/{name}"] = np.asarray(v)
        for p, v in jax.tree_util.tree_leaves_with_path(state.params):
            out[f"{u}/params{jax.tree_util.keystr(p)}"] = np.asarray(v)
np.savez(sys.argv[1], **out)
print(len(out))
