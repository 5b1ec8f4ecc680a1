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
