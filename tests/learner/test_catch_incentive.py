"""benchmarks/catch_incentive.py's arithmetic: the returns it checks the critic against, the
episode clock it prices a catch by, and its distance bins."""

import sys

import numpy as np
import pytest

from tests.league_db.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
import catch_incentive  # noqa: E402


def test_returns_stop_at_a_terminal_step_bootstrap_a_timeout_and_the_rollouts_tail():
    rewards = np.array([[1.0, 1.0, 1.0], [2.0, 1.0, 1.0], [3.0, 1.0, 1.0]])
    terminated = np.zeros((3, 3), bool)
    terminated[1, 0] = True  # lane 0's episode ends at step 1 (a catch)
    truncated = np.zeros((3, 3), bool)
    truncated[1, 2] = True  # lane 2's times out at step 1: its state there is worth 4
    final_values = np.full((3, 3), 4.0)
    bootstrap = np.array([10.0, 10.0, 10.0])
    got = catch_incentive.discounted_returns(rewards, terminated, truncated, final_values, bootstrap, gamma=0.5)
    assert got[:, 0].tolist() == [1.0 + 0.5 * 2.0, 2.0, 3.0 + 0.5 * 10.0]  # nothing crosses the end
    assert got[:, 1].tolist() == [1 + 0.5 * (1 + 0.5 * (1 + 5.0)), 1 + 0.5 * (1 + 5.0), 1 + 5.0]
    assert got[:, 2].tolist() == [1 + 0.5 * (1 + 0.5 * 4.0), 1 + 0.5 * 4.0, 1 + 5.0]  # not the next episode's


def test_the_episode_clock_restarts_after_every_end():
    done = np.array([[False], [True], [False], [False], [True], [False]])
    assert catch_incentive.episode_steps_done(done)[:, 0].tolist() == [1, 2, 1, 2, 3, 1]


def test_bins_count_each_step_once_and_leave_empty_bins_without_a_mean():
    distance = np.array([0.6, 0.7, 1.2, 9.0])
    rows = catch_incentive.binned(distance, {"value": np.array([1.0, 3.0, 5.0, 7.0])})
    assert sum(r["steps"] for r in rows) == 4
    by_lo = {r["distance_m"][0]: r for r in rows}
    assert by_lo[0.55]["steps"] == 2 and by_lo[0.55]["value"] == pytest.approx(2.0)
    assert by_lo[1.0]["value"] == 5.0 and by_lo[5.0]["value"] == 7.0
    assert by_lo[0.0]["steps"] == 0 and by_lo[0.0]["value"] is None


def test_first_episodes_count_the_lanes_that_came_near_and_those_that_were_caught():
    distance = np.array([[3.0, 3.0, 3.0], [0.9, 2.0, 0.5], [0.5, 2.0, 3.0], [0.9, 0.7, 3.0]])
    done = np.zeros((4, 3), bool)
    caught = np.zeros((4, 3), bool)
    done[2, 0] = caught[2, 0] = True  # lane 0: near, then caught
    done[1, 1] = True  # lane 1: a fall at step 1; it came near only in its next episode
    # lane 2: near (0.5 m) and never caught
    got = catch_incentive.first_episodes(distance, done, caught)
    assert got == {"near_m": 1.0, "lanes": 3, "came_near": 2, "came_near_and_caught": 1}
