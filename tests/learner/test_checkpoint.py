"""Checkpoint files: exact round trip, corruption and mismatch rejected."""

import jax
import numpy as np
import pytest

from services.common import checkpoint
from services.learner import ppo
from sim.networks import PolicyNetworks


@pytest.fixture(scope="module")
def learner():
    networks = PolicyNetworks(actor_obs_size=5, critic_obs_size=7, action_size=3)
    state = ppo.init_learner(networks, ppo.PPOConfig(), jax.random.PRNGKey(0))
    return networks, state


def test_round_trip_is_exact(tmp_path, learner):
    networks, state = learner
    path = tmp_path / "a.ckpt"
    digest = checkpoint.save(path, state, {"iteration": 3, "role": "prey"})
    target = ppo.init_learner(networks, ppo.PPOConfig(), jax.random.PRNGKey(99))
    restored, metadata, digest2 = checkpoint.load(path, target)
    assert digest == digest2 and metadata == {"iteration": 3, "role": "prey"}
    assert checkpoint.metadata_of(path) == metadata  # readable before a target exists
    for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(restored)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_corrupted_file_is_rejected(tmp_path, learner):
    _, state = learner
    path = tmp_path / "b.ckpt"
    checkpoint.save(path, state, {})
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(checkpoint.CheckpointError, match="corrupted"):
        checkpoint.load(path, state)


def test_missing_hash_and_wrong_structure_are_rejected(tmp_path, learner):
    _, state = learner
    path = tmp_path / "c.ckpt"
    checkpoint.save(path, state, {})
    other = ppo.init_learner(PolicyNetworks(9, 7, 3), ppo.PPOConfig(), jax.random.PRNGKey(0))
    with pytest.raises(checkpoint.CheckpointError, match="shape|match"):
        checkpoint.load(path, other)
    (tmp_path / "c.ckpt.sha256").unlink()
    with pytest.raises(checkpoint.CheckpointError, match="unverifiable"):
        checkpoint.load(path, state)


def test_latest_passes_over_a_save_cut_short_by_a_crash(tmp_path, learner):
    # A SIGKILL between the file and its .sha256 (written last) must not stop a restart:
    # the newest complete checkpoint resumes.
    _, state = learner
    checkpoint.save(tmp_path / "step-0000000002.ckpt", state, {"update": 2})
    checkpoint.save(tmp_path / "step-0000000004.ckpt", state, {"update": 4})
    assert checkpoint.latest(tmp_path, "step-*.ckpt").name == "step-0000000004.ckpt"
    (tmp_path / "step-0000000004.ckpt.sha256").unlink()
    assert checkpoint.latest(tmp_path, "step-*.ckpt").name == "step-0000000002.ckpt"
    (tmp_path / "step-0000000002.ckpt.sha256").unlink()
    assert checkpoint.latest(tmp_path, "step-*.ckpt") is None


def test_not_a_checkpoint(tmp_path, learner):
    _, state = learner
    path = tmp_path / "d.ckpt"
    checkpoint.save(path, {"x": np.zeros(2)}, {})
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.load(path, state)
    path.write_bytes(b"not msgpack at all")
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.metadata_of(path)


def test_policy_params_come_out_of_a_blob_exactly_and_a_wrong_blob_is_refused(learner):
    from sim.networks import policy_params

    networks, state = learner
    blob = checkpoint.to_bytes(state, {"role": "predator"})
    template = policy_params(networks.init(jax.random.PRNGKey(5)))
    got = checkpoint.policy_params_from_blob(template, blob)
    want = policy_params(state.params)
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    for a, b in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(got)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.policy_params_from_blob(template, b"\x81\xa1x\x01")
    other = policy_params(PolicyNetworks(actor_obs_size=6, critic_obs_size=7, action_size=3).init(jax.random.PRNGKey(0)))
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.policy_params_from_blob(other, blob)
    # The league's policy-only blob reads back the same, at a sixth of the whole state's bytes.
    policy_blob = checkpoint.policy_to_bytes(want, {"role": "predator"})
    again = checkpoint.policy_params_from_blob(template, policy_blob)
    for a, b in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(policy_blob) < len(blob) / 3
    assert checkpoint.metadata_of_bytes(policy_blob)["contents"] == "policy"


def test_the_policy_cache_fetches_each_blob_once_keeps_the_latest_and_refuses_a_foreign_one(learner):
    import hashlib

    from sim.networks import policy_params

    networks, state = learner
    template = policy_params(networks.init(jax.random.PRNGKey(5)))
    blobs = {f"r:prey:{i}": checkpoint.policy_to_bytes(policy_params(state.params), {"step": i}) for i in range(3)}
    sha = {k: hashlib.sha256(b).hexdigest() for k, b in blobs.items()}

    class League:  # league_db's blob fetch, counted
        fetches: list = []

        def fetch_blob(self, checkpoint_id):
            self.fetches.append(checkpoint_id)
            return blobs[checkpoint_id]

    league, cache = League(), checkpoint.PolicyCache(template, size=2)
    for ckpt in ("r:prey:0", "r:prey:1", "r:prey:0", "r:prey:2", "r:prey:1"):
        cache.get(league, ckpt, sha[ckpt])
    # 0 and 1 fetched; 0 again from memory (now the newest); 2 pushes out 1; 1 fetched again.
    assert league.fetches == ["r:prey:0", "r:prey:1", "r:prey:2", "r:prey:1"] and cache.fetched == 4
    assert list(cache.items) == [sha["r:prey:2"], sha["r:prey:1"]]
    with pytest.raises(checkpoint.CheckpointError, match="sha256 differs"):
        cache.get(league, "r:prey:0", "0" * 64)  # league_db gave other bytes than matchmaking named
    assert "0" * 64 not in cache.items
