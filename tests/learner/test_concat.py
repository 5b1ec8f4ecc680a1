"""Joining several trajectories along the env axis (sim/compact.py; the learner's batches when
learner.trajectories_per_update > 1)."""

import numpy as np

from sim import compact

_concat = compact.join_with_vision


def _item(rng, T=4, B=3, F=5):
    c = compact.CompactTrajectory(
        features=rng.normal(size=(T, B, F)).astype(np.float16), history0=rng.normal(size=(B, 2, 33)).astype(np.float16),
        action=rng.normal(size=(T, B, 12)).astype(np.float16), log_prob=rng.normal(size=(T, B)).astype(np.float32),
        reward=rng.normal(size=(T, B, 3)).astype(np.float16), flags=rng.integers(0, 3, (T, B)).astype(np.uint8),
        bootstrap_features=rng.normal(size=(B, F)).astype(np.float16),
        truncated_index=np.array([1, 7, -1, -1], np.int32), truncated_features=rng.normal(size=(4, F)).astype(np.float16))
    v = compact.VisionCompact(
        actor_extra=rng.normal(size=(T, B, 2)).astype(np.float16), lidar=rng.integers(0, 255, (T, B, 6)).astype(np.uint8),
        visible=rng.integers(0, 2, (T, B)).astype(np.uint8), target=rng.normal(size=(T, B, 6)).astype(np.float16),
        memory0=rng.normal(size=(B, 8)).astype(np.float16))
    return c, v


def test_trajectories_join_on_their_env_axes_with_truncations_rebased():
    rng = np.random.default_rng(0)
    (c0, v0), (c1, v1) = _item(rng), _item(rng)
    c, v = _concat([(c0, v0), (c1, v1)])
    assert c.features.shape == (4, 6, 5) and c.history0.shape == (6, 2, 33) and c.bootstrap_features.shape == (6, 5)
    np.testing.assert_array_equal(c.action[:, 3:], c1.action)
    np.testing.assert_array_equal(c.history0[3:], c1.history0)
    assert v.lidar.shape == (4, 6, 6) and v.memory0.shape == (6, 8)
    np.testing.assert_array_equal(v.memory0[3:], v1.memory0)
    # flat t * B + b: (t=0, b=1) and (t=2, b=1) in each; the second trajectory's envs are 3..5
    assert list(c.truncated_index) == [1, 13, 4, 16, -1, -1, -1, -1]
    np.testing.assert_array_equal(c.truncated_features[2:4], c1.truncated_features[:2])
    assert _concat([(c0, None), (c1, None)])[1] is None


def test_trajectories_of_different_env_counts_join_with_each_ones_truncations_rebased():
    rng = np.random.default_rng(1)
    (c0, _), (c1, _) = _item(rng, B=3), _item(rng, B=5)
    c, _ = _concat([(c0, None), (c1, None)])
    assert c.features.shape == (4, 8, 5)
    # (t=0, b=1), (t=2, b=1) of the first; (t=0, b=1), (t=1, b=2) of the second (flat 7 = 1 * 5 + 2), at envs 3..7
    assert list(c.truncated_index) == [1, 17, 4, 13, -1, -1, -1, -1]
    flat = np.asarray(c.truncated_index[:4])
    np.testing.assert_array_equal(c.features[flat // 8, flat % 8][2:], c1.features[[0, 1], [1, 2]])
