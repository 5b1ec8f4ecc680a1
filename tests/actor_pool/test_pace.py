"""The actors' pace throttle (services/actor_pool/pace.py), with threads and no env."""

import threading
import time

from services.actor_pool.pace import PaceThrottle, pace_problem


def test_a_worker_waits_for_a_new_version_after_its_limit():
    pace = PaceThrottle(limit=2, timeout_s=5.0)
    pace.saw_version("prey", 3)
    pace.saw_version("predator", 7)
    for _ in range(2):
        assert pace.wait(["prey", "predator"])
        pace.sent("prey", 3)
        pace.sent("predator", 7)
    released = threading.Event()

    def worker():
        assert pace.wait(["prey", "predator"])
        released.set()

    t = threading.Thread(target=worker)
    t.start()
    time.sleep(0.3)
    assert not released.is_set()  # both roles at their limit under versions 3 and 7
    pace.saw_version("prey", 2)  # an older version frees nothing
    time.sleep(0.2)
    assert not released.is_set()
    pace.saw_version("prey", 4)  # still blocked: the predator is at its limit too
    time.sleep(0.2)
    assert not released.is_set()
    pace.saw_version("predator", 8)
    t.join(timeout=2.0)
    assert released.is_set() and pace.timeouts == 0
    assert pace.waited_s >= 0.6


def test_only_the_learning_roles_count_and_a_wait_times_out():
    pace = PaceThrottle(limit=1, timeout_s=0.3)
    pace.saw_version("prey", 0)
    pace.saw_version("predator", 0)
    pace.sent("prey", 0)
    assert pace.wait(["predator"])  # the prey is frozen in this assignment: its count is no bar
    start = time.monotonic()
    assert not pace.wait(["prey"])  # no learner answers: go on after the timeout, counted
    assert 0.25 <= time.monotonic() - start < 2.0
    assert pace.timeouts == 1
    # a trajectory under an older version does not count against the newest one
    pace.saw_version("prey", 1)
    pace.sent("prey", 0)
    assert pace.wait(["prey"])


def test_limit_zero_never_waits_and_stop_ends_a_wait():
    free = PaceThrottle(limit=0, timeout_s=0.1)
    free.saw_version("prey", 0)
    for _ in range(5):
        free.sent("prey", 0)
        assert free.wait(["prey"])
    pace = PaceThrottle(limit=1, timeout_s=30.0)
    pace.saw_version("prey", 0)
    pace.sent("prey", 0)
    stop = threading.Event()
    threading.Timer(0.2, stop.set).start()
    start = time.monotonic()
    assert not pace.wait(["prey"], stop)
    assert time.monotonic() - start < 2.0 and pace.timeouts == 0


def test_a_pace_that_cannot_fill_an_update_is_named():
    assert pace_problem(0, 1, 8, matchmaking=True) is None  # never waits
    assert pace_problem(2, 2, 2, matchmaking=True) is None
    assert pace_problem(1, 2, 2, matchmaking=False) is None  # same-era: two workers send two per version
    # With league opponents one worker can be a role's only supplier: alone it must fill an update.
    assert "only supplier" in pace_problem(1, 2, 2, matchmaking=True)
    assert "sends fewer trajectories" in pace_problem(1, 2, 3, matchmaking=False)
