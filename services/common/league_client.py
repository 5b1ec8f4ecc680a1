"""The league_db client every service (and the CLI) uses; it speaks only Zenoh queries.

Requests are retried until `timeout_s` while no league_db answers (a session's first queries
can go out before its links are up, and league_db may be restarting); every write is safe to
retry (checkpoint registration is keyed by (run, role, step) and bytes, results by result_id).
"""

from __future__ import annotations

import hashlib
import time
from typing import Any

import zenoh

from services.common import codec, keys


class LeagueError(RuntimeError):
    """league_db answered with an error."""

    def __init__(self, message: str, kind: str):
        super().__init__(message)
        self.kind = kind


class LeagueUnavailable(RuntimeError):
    """No league_db answered within the timeout."""


class LeagueClient:
    def __init__(self, session: zenoh.Session, run: str, timeout_s: float = 10.0):
        self.session = session
        self.run = run
        self.timeout_s = timeout_s
        keys.run_prefix(run)  # validates the run id

    def call(self, op: str, body: dict[str, Any] | None = None, timeout_s: float | None = None) -> Any:
        payload = codec.encode(body or {})
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        delay = 0.01
        while True:
            remaining = deadline - time.monotonic()
            replies = self.session.get(
                keys.league(self.run, op), payload=payload, timeout=max(0.05, min(remaining, 30.0)),
                priority=zenoh.Priority.INTERACTIVE_HIGH, congestion_control=zenoh.CongestionControl.BLOCK,
            )
            for reply in replies:
                if reply.ok is not None:
                    try:
                        return codec.decode(reply.ok.payload.to_bytes())["result"]
                    except (codec.BadMessage, KeyError) as err:
                        raise LeagueError(f"league_db sent an unreadable reply: {err}", "bad_reply") from err
                try:
                    err = codec.decode(reply.err.payload.to_bytes())
                except codec.BadMessage:
                    # not league_db's: Zenoh's own error reply (e.g. "Timeout" while it restarts)
                    continue
                if err.get("kind") == "overloaded" and time.monotonic() < deadline:
                    break
                raise LeagueError(err.get("error", "league_db error"), err.get("kind", "unknown"))
            if time.monotonic() >= deadline:
                raise LeagueUnavailable(f"no league_db answered {op!r} for run {self.run!r}")
            time.sleep(delay)
            delay = min(delay * 2, 0.5)

    # --- writes ---

    def register_checkpoint(self, role: str, learner_step: int, env_steps: int, blob: bytes,
                            parent_id: str | None = None) -> dict[str, Any]:
        return self.call("register_checkpoint", {
            "role": role, "learner_step": learner_step, "env_steps": env_steps, "blob": blob, "parent_id": parent_id,
        })

    def report_results(self, results: list[dict[str, Any]]) -> dict[str, int]:
        return self.call("results", {"results": results})

    def write_ratings(self, ratings: list[dict[str, Any]]) -> dict[str, int]:
        return self.call("ratings", {"ratings": ratings})

    # --- reads ---

    def checkpoints(self, role: str | None = None) -> list[dict[str, Any]]:
        return self.call("checkpoints", {"role": role} if role else {})

    def fetch_blob(self, checkpoint_id: str) -> bytes:
        """The checkpoint's bytes, fetched in chunks and verified against its sha256."""
        parts, offset, size, sha = [], 0, None, None
        while size is None or offset < size:
            chunk = self.call("blob", {"checkpoint_id": checkpoint_id, "offset": offset})
            size, sha = chunk["size"], chunk["sha256"]
            if not chunk["data"] and offset < size:
                raise LeagueError("empty blob chunk", "internal")
            parts.append(chunk["data"])
            offset += len(chunk["data"])
        data = b"".join(parts)
        if hashlib.sha256(data).hexdigest() != sha:
            raise LeagueError(f"blob of {checkpoint_id} failed verification after transfer", "corrupt")
        return data

    def standings(self, role: str | None = None, source: str | None = None) -> list[dict[str, Any]]:
        return self.call("standings", {k: v for k, v in (("role", role), ("source", source)) if v})

    def matrix(self, source: str | None = None) -> dict[str, Any]:
        return self.call("matrix", {"source": source} if source else {})

    def matches(self, limit: int = 50, source: str | None = None) -> list[dict[str, Any]]:
        return self.call("matches", {"limit": limit, **({"source": source} if source else {})})
