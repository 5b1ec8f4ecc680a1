"""Data-parallel PPO (services/learner/data_parallel.py): one update with the batch split over
two devices equals the single-device update. Two CPU devices are forced in a subprocess (the
flag must be set before JAX starts; the test process keeps one device)."""

import json
import os
import subprocess
import sys

from tests.league_db.conftest import ROOT

SCRIPT = r'''
import json, sys
import jax, numpy as np
from services.learner.service import Learner, TrainState, load_learner_file
from sim import compact

assert len(jax.local_devices()) == 2, jax.local_devices()
over = {"learner.max_truncated": 8, "ppo.minibatches": 2, "ppo.epochs": 2, "learner.checkpoint_dir": sys.argv[1]}
single = Learner(load_learner_file(None, over), "prey")
dp = Learner(load_learner_file(None, {**over, "learner.data_parallel": True}), "prey")
F, H = single.layout.num_features, single.layout.history_len
r = np.random.default_rng(0)

def trajectory(T, B):
    return compact.CompactTrajectory(
        features=r.normal(size=(T, B, F)).astype(np.float16), history0=r.normal(size=(B, H - 1, 33)).astype(np.float16),
        action=r.normal(size=(T, B, 12)).astype(np.float16), log_prob=(r.normal(size=(T, B)) - 15).astype(np.float32),
        reward=r.normal(size=(T, B, 3)).astype(np.float16), flags=np.where(r.random((T, B)) < 0.1, 1, 0).astype(np.uint8),
        bootstrap_features=r.normal(size=(B, F)).astype(np.float16),
        truncated_index=np.array([5, 17] + [-1] * 6, np.int32), truncated_features=r.normal(size=(8, F)).astype(np.float16))

def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]

ppo_state, _ = single.initial_state()
state = TrainState(ppo_state, {}, jax.random.PRNGKey(3))
out = {"cards": dp.counters.get("data_parallel_cards")}
for B in (4, 3):  # 3 envs do not split over 2 cards: replicated
    c = trajectory(8, B)
    s1, m1 = single.step(state, (c, None))
    placed, split = dp.data_parallel.place_batch(c, None)
    cs = placed[0]
    s2, m2 = dp.step(dp.data_parallel.place_state(state), placed)
    s1, s2 = s1.ppo, s2.ppo
    diff = np.concatenate([np.abs(a - b).ravel() for a, b in zip(leaves(s1.params), leaves(s2.params))])
    moved = max(float(np.abs(a - b).max()) for a, b in zip(leaves(ppo_state.params), leaves(s1.params)))
    out[B] = {"split": split, "shard_envs": cs.features.addressable_shards[0].data.shape[1],
              "state_cards": len(jax.tree_util.tree_leaves(s2.params)[0].sharding.device_set),
              "max_diff": float(diff.max()), "p99_diff": float(np.quantile(diff, 0.99)), "moved": moved,
              "metrics": {k: [float(m1[k]), float(m2[k])] for k in ("loss/value", "loss/policy", "ppo/approx_kl")}}
print("RESULT " + json.dumps(out))
'''


def test_a_split_batch_gives_the_single_device_update(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu",
               PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "ckpt")], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stderr[-3000:]
    out = json.loads(lines[-1][len("RESULT "):])
    assert out["cards"] == 2
    split, whole = out["4"], out["3"]
    assert split["split"] and split["shard_envs"] == 2 and split["state_cards"] == 2
    assert not whole["split"] and whole["shard_envs"] == 3  # the fallback: replicated, still correct
    for case in (split, whole):
        assert case["moved"] > 1e-4  # the update changed the params ...
        assert case["p99_diff"] < 1e-6 and case["max_diff"] < 1e-3, case  # ... the same way on 1 and 2 cards
        for single, parallel in case["metrics"].values():
            assert abs(single - parallel) <= 1e-5 * max(1.0, abs(single)), case
