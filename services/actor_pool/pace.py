"""Keeping the actors at the learners' pace (`actor_pool.max_rollouts_per_version`).

A worker that has already published `limit` trajectories of a role under that role's newest
param version waits for the next version before its next rollout. On one shared card the GPU
time of rollouts that would reach the learner stale (and be dropped, or learned from at a large
policy lag) goes to the learners instead. A wait is bounded by `timeout_s`, so a learner that
needs more trajectories per update than the pool sends per version never deadlocks the pool:
the worker goes on and the timeout is counted.
"""

from __future__ import annotations

import threading
import time


def pace_problem(limit: int, workers: int, trajectories_per_update: int, matchmaking: bool) -> str | None:
    """Why a pace `limit` (trajectories per role per version, per worker) would stall the
    learners, or None. Each update waits for `trajectories_per_update` trajectories acted with
    the newest version. Same-era, every worker feeds both roles: the pool sends limit x workers
    per version. A league opponent feeds only the asking role, so one worker can be a role's only
    supplier for a whole assignment, and it alone must be able to fill an update. Short of that,
    every update waits out pace_timeout_s."""
    if limit <= 0:
        return None
    if matchmaking and limit < trajectories_per_update:
        return (f"actor_pool.max_rollouts_per_version = {limit} is less than learner.trajectories_per_update = "
                f"{trajectories_per_update}: with matchmaking on, a worker on a league assignment can be its role's "
                "only supplier, and every update would wait out actor_pool.pace_timeout_s (use 0, or at least "
                f"{trajectories_per_update})")
    if limit * workers < trajectories_per_update:
        return (f"actor_pool.max_rollouts_per_version = {limit} x actor_pool.workers = {workers} sends fewer trajectories "
                f"per version than learner.trajectories_per_update = {trajectories_per_update}: every update would "
                "wait out actor_pool.pace_timeout_s")
    return None


class PaceThrottle:
    def __init__(self, limit: int, timeout_s: float):
        self.limit, self.timeout_s = limit, timeout_s
        self._cond = threading.Condition()
        self._latest: dict[str, int] = {}  # role -> newest param version seen
        self._sent: dict[str, tuple[int, int]] = {}  # role -> (version, trajectories sent under it)
        self.waited_s = 0.0
        self.timeouts = 0

    def saw_version(self, role: str, version: int) -> None:
        """A params message arrived (any thread)."""
        with self._cond:
            if version > self._latest.get(role, -(2**62)):
                self._latest[role] = version
                self._cond.notify_all()

    def sent(self, role: str, version: int) -> None:
        """A trajectory of `role` acted with `version` was published."""
        with self._cond:
            last, count = self._sent.get(role, (version, 0))
            self._sent[role] = (version, count + 1 if last == version else 1)

    def _blocked(self, roles) -> bool:
        for role in roles:
            version, count = self._sent.get(role, (None, 0))
            if version is not None and version == self._latest.get(role) and count >= self.limit:
                return True
        return False

    def wait(self, roles, stop: threading.Event | None = None) -> bool:
        """Block until no role in `roles` is at its limit -> True; False after timeout_s (counted)
        or when `stop` is set. A limit <= 0 never blocks."""
        if self.limit <= 0:
            return True
        start = time.monotonic()
        with self._cond:
            try:
                while self._blocked(roles):
                    left = self.timeout_s - (time.monotonic() - start)
                    if left <= 0:
                        self.timeouts += 1
                        return False
                    if stop is not None and stop.is_set():
                        return False
                    self._cond.wait(min(left, 0.1))
                return True
            finally:
                self.waited_s += time.monotonic() - start
