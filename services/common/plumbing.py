"""Service plumbing shared by the learner, actor pool and evaluator: bounded inboxes, bulk
publishers, rejection counters and the status queryable."""

from __future__ import annotations

import logging
import queue
import threading
from typing import Any, Callable

import zenoh

from services.common import codec

log = logging.getLogger("pounce")

BULK_PRIORITY = zenoh.Priority.DATA_LOW  # trajectories and params: below control messages


class Rejections:
    """Counts rejected messages per kind and logs the first of each kind only."""

    def __init__(self, name: str):
        self.name = name
        self.lock = threading.Lock()
        self.counts: dict[str, int] = {}

    def __call__(self, kind: str, detail: str):
        with self.lock:
            first = kind not in self.counts
            self.counts[kind] = self.counts.get(kind, 0) + 1
        if first:
            log.warning("%s rejected a message (%s): %s; further ones of this kind are only counted",
                        self.name, kind, detail)

    def snapshot(self) -> dict[str, int]:
        with self.lock:
            return dict(self.counts)


class BoundedInbox:
    """A subscriber callback feeding a bounded queue (never zenoh's 256-deep default).

    `block` makes a full inbox push back on the sender (with BLOCK congestion control the
    publisher waits: a slow consumer slows its producers); `drop_oldest` keeps the newest.
    """

    def __init__(self, capacity: int, on_full: str = "block"):
        if on_full not in ("block", "drop_oldest"):
            raise ValueError(f"on_full must be block or drop_oldest, got {on_full!r}")
        self.queue: queue.Queue = queue.Queue(maxsize=capacity)
        self.on_full = on_full
        self.dropped = 0
        self.closed = threading.Event()

    def __call__(self, sample: zenoh.Sample):
        payload = sample.payload.to_bytes()
        key = str(sample.key_expr)
        while not self.closed.is_set():
            try:
                self.queue.put((key, payload), timeout=0.2 if self.on_full == "block" else 0)
                return
            except queue.Full:
                if self.on_full == "drop_oldest":
                    try:
                        self.queue.get_nowait()
                        self.dropped += 1
                    except queue.Empty:
                        pass

    def get(self, timeout: float):
        """-> (key, payload) or None after `timeout` seconds."""
        try:
            return self.queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self):
        self.closed.set()


def bulk_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    return session.declare_publisher(key, priority=BULK_PRIORITY, congestion_control=zenoh.CongestionControl.BLOCK)


def declare_status(session: zenoh.Session, key: str, status: Callable[[], dict[str, Any]]) -> zenoh.Queryable:
    """A queryable answering this process's counters, in the versioned control codec like every
    other control message (`codec.ok(status)`)."""

    def on_query(query: zenoh.Query):
        try:
            # Reply on our own key: replies to a wildcard query that share a key are consolidated
            # into one, so every process must answer under its own name.
            query.reply(key, codec.ok(status()))
        except Exception as err:  # a status query must never take the process down
            log.warning("status query failed: %s", err)

    return session.declare_queryable(key, on_query)


def query_status(session: zenoh.Session, key: str, timeout_s: float = 5.0) -> list[dict[str, Any]]:
    """Every status that answers `key` (a wildcard: one per process). A reply that is not a
    versioned status map is logged and left out: one bad process never hides the others."""
    out = []
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            result = codec.decode(reply.ok.payload.to_bytes(), max_bytes=1 << 22).get("result")
            if not isinstance(result, dict):
                raise codec.BadMessage("bad_status", f"status is {type(result).__name__}, not a map")
        except codec.BadMessage as err:
            log.warning("status reply on %s left out: %s", reply.ok.key_expr, err)
            continue
        out.append(result)
    return out
