"""The league store: checkpoints (metadata + blobs), results, ratings, and the queries on them.

Writes go through `transaction()` so the service can commit many requests at once (group
commit) while each request stays all-or-nothing (a savepoint each). A blob is durable before its
checkpoint row is inserted, and a result's aggregates change in the same transaction as the
result row; an already-seen `result_id` is acknowledged again without counting twice.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from typing import Any, Iterator

from services.league_db.blobs import BlobError, BlobStore
from services.league_db.db import Database
from sim import outcome as outcomes

ROLES = ("predator", "prey")
OUTCOMES = outcomes.COLUMNS  # a column each in results and matrix_cells
_COUNTS = ", ".join(OUTCOMES)
SOURCES = ("training", "evaluation")
MAX_RESULTS_PER_REQUEST = 10_000


class RequestError(ValueError):
    """A request that is well-formed bytes but cannot be applied (unknown id, bad field...)."""


def _need(body: dict, key: str, kind, what: str | None = None):
    if key not in body:
        raise RequestError(f"missing field {key!r}")
    value = body[key]
    if kind is int and isinstance(value, bool) or not isinstance(value, kind):
        raise RequestError(f"field {key!r} must be {what or kind.__name__}, got {type(value).__name__}")
    return value


def _count(body: dict, key: str) -> int:
    value = _need(body, key, int, "a non-negative integer")
    if value < 0:
        raise RequestError(f"field {key!r} must be >= 0, got {value}")
    return value


class LeagueStore:
    def __init__(self, db_url: str, blob_dir: str, read_only: bool = False):
        self.db = Database(db_url, read_only=read_only)
        self.blobs = BlobStore(blob_dir, create=not read_only)
        if not read_only:
            self.db.migrate()
        for table in ("results", "matrix_cells"):
            missing = [c for c in OUTCOMES if c not in self.db.columns(table)]
            if missing:  # sim.outcome grew an outcome: a migration must add its columns first
                raise RuntimeError(f"league database table {table} has no column for the outcomes {missing}; "
                                   "add a migration in services/league_db/db.py")
        self._in_transaction = False

    def close(self):
        self.db.close()

    # --- transactions ---

    @contextlib.contextmanager
    def transaction(self) -> Iterator[None]:
        self.db.begin()
        self._in_transaction = True
        try:
            yield
            self.db.commit()
        except BaseException:
            self.db.rollback()
            raise
        finally:
            self._in_transaction = False

    @contextlib.contextmanager
    def request(self) -> Iterator[None]:
        """One request's writes: a savepoint inside the batch transaction (or its own one)."""
        if not self._in_transaction:
            with self.transaction():
                yield
            return
        self.db.execute("SAVEPOINT request")
        try:
            yield
        except BaseException:
            self.db.execute("ROLLBACK TO SAVEPOINT request")
            self.db.execute("RELEASE SAVEPOINT request")
            raise
        self.db.execute("RELEASE SAVEPOINT request")

    # --- writes ---

    def _ensure_run(self, run: str):
        self.db.execute("INSERT INTO runs (run, created) VALUES (?, ?) ON CONFLICT (run) DO NOTHING", (run, time.time()))

    def register_checkpoint(self, run: str, body: dict[str, Any]) -> dict[str, Any]:
        role = _need(body, "role", str)
        if role not in ROLES:
            raise RequestError(f"role must be predator or prey, got {role!r}")
        learner_step = _count(body, "learner_step")
        env_steps = _count(body, "env_steps")
        parent_id = body.get("parent_id")
        if parent_id is not None and not isinstance(parent_id, str):
            raise RequestError("parent_id must be a string or null")
        blob = _need(body, "blob", bytes, "bytes")
        if not blob:
            raise RequestError("blob is empty")
        # The blob is durable before any metadata refers to it.
        sha = self.blobs.put(blob)
        with self.request():
            self._ensure_run(run)
            if parent_id is not None and not self._exists(parent_id):
                raise RequestError(f"unknown parent checkpoint {parent_id!r}")
            existing = self.db.query(
                "SELECT id, blob_sha256 FROM checkpoints WHERE run = ? AND role = ? AND learner_step = ?",
                (run, role, learner_step),
            )
            if existing:
                if existing[0][1] != sha:
                    raise RequestError(
                        f"{role} step {learner_step} of run {run!r} is already registered with other bytes"
                    )
                return self.checkpoint(existing[0][0])  # a retry: same answer, nothing new
            ckpt_id = f"{run}:{role}:{learner_step:010d}"
            self.db.execute(
                "INSERT INTO checkpoints (id, run, role, learner_step, env_steps, parent_id, blob_sha256, size, created)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (ckpt_id, run, role, learner_step, env_steps, parent_id, sha, len(blob), time.time()),
            )
        return self.checkpoint(ckpt_id)

    def report_results(self, run: str, body: dict[str, Any]) -> dict[str, int]:
        results = _need(body, "results", list, "a list")
        if len(results) > MAX_RESULTS_PER_REQUEST:
            raise RequestError(f"at most {MAX_RESULTS_PER_REQUEST} results per request, got {len(results)}")
        known: dict[str, tuple] = {}  # checkpoint id -> (role, run), looked up once per request
        parsed = [self._parse_result(run, r, known) for r in results]
        accepted = 0
        with self.request():
            self._ensure_run(run)
            for row in parsed:
                cur = self.db.execute(
                    f"INSERT INTO results (result_id, run, predator_ckpt, prey_ckpt, {_COUNTS}, episodes,"
                    " mean_time_to_capture, source, seeds, sim_version, recording, created)"
                    f" VALUES ({', '.join('?' * (len(OUTCOMES) + 11))}) ON CONFLICT (result_id) DO NOTHING",
                    (row["result_id"], run, row["predator_ckpt"], row["prey_ckpt"], *[row[o] for o in OUTCOMES],
                     row["episodes"], row["mean_time_to_capture"], row["source"], json.dumps(row["seeds"]),
                     row["sim_version"], row["recording"], time.time()),
                )
                if cur.rowcount != 1:
                    continue  # seen before: acknowledged, not counted again
                accepted += 1
                self._add_to_aggregates(run, row)
        return {"accepted": accepted, "duplicates": len(parsed) - accepted}

    def _parse_result(self, run: str, r: Any, known: dict[str, tuple]) -> dict[str, Any]:
        if not isinstance(r, dict):
            raise RequestError("each result must be a map")
        row = {
            "result_id": _need(r, "result_id", str),
            "predator_ckpt": _need(r, "predator_ckpt", str),
            "prey_ckpt": _need(r, "prey_ckpt", str),
            **{o: _count(r, o) for o in OUTCOMES},
            "episodes": _count(r, "episodes"),
            "source": _need(r, "source", str),
            "sim_version": _need(r, "sim_version", str),
            "seeds": r.get("seeds", []),
            "mean_time_to_capture": r.get("mean_time_to_capture"),
            "recording": r.get("recording"),
        }
        if not row["result_id"] or len(row["result_id"]) > 200:
            raise RequestError("result_id must be 1..200 characters")
        if row["source"] not in SOURCES:
            raise RequestError(f"source must be training or evaluation, got {row['source']!r}")
        if row["episodes"] != sum(row[o] for o in OUTCOMES):
            raise RequestError(f"result {row['result_id']!r}: episodes != sum of outcome counts")
        if not isinstance(row["seeds"], list) or not all(isinstance(s, int) for s in row["seeds"]):
            raise RequestError("seeds must be a list of integers")
        t = row["mean_time_to_capture"]
        if t is not None and (not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t)):
            raise RequestError("mean_time_to_capture must be a finite number or null")
        if row["recording"] is not None and not isinstance(row["recording"], str):
            raise RequestError("recording must be a string or null")
        for field, role in (("predator_ckpt", "predator"), ("prey_ckpt", "prey")):
            if row[field] not in known:
                found = self.db.query("SELECT role, run FROM checkpoints WHERE id = ?", (row[field],))
                if not found:
                    raise RequestError(f"unknown checkpoint {row[field]!r}")
                known[row[field]] = tuple(found[0])
            if known[row[field]] != (role, run):
                owner_role, owner_run = known[row[field]]
                raise RequestError(f"{field} {row[field]!r} is a {owner_role} checkpoint of run {owner_run!r}")
        return row

    def _add_to_aggregates(self, run: str, row: dict[str, Any]):
        counts = [row[o] for o in OUTCOMES]
        capture_sum = (row["mean_time_to_capture"] or 0.0) * row[outcomes.Outcome.CAUGHT.name.lower()]
        summed = ", ".join(f"{c} = matrix_cells.{c} + excluded.{c}" for c in (*OUTCOMES, "episodes", "capture_time_sum"))
        self.db.execute(
            f"INSERT INTO matrix_cells (run, predator_ckpt, prey_ckpt, source, {_COUNTS}, episodes, capture_time_sum)"
            f" VALUES ({', '.join('?' * (len(OUTCOMES) + 6))})"
            f" ON CONFLICT (run, predator_ckpt, prey_ckpt, source) DO UPDATE SET {summed}",
            (run, row["predator_ckpt"], row["prey_ckpt"], row["source"], *counts, row["episodes"], capture_sum),
        )
        predator_wins, prey_wins = outcomes.predator_wins(row), outcomes.prey_wins(row)
        falls = outcomes.falls(row)
        for ckpt, wins, losses in (
            (row["predator_ckpt"], predator_wins, prey_wins),
            (row["prey_ckpt"], prey_wins, predator_wins),
        ):
            self.db.execute(
                "INSERT INTO checkpoint_totals (run, checkpoint_id, source, games, wins, losses, falls)"
                " VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT (run, checkpoint_id, source) DO UPDATE SET"
                " games = checkpoint_totals.games + excluded.games,"
                " wins = checkpoint_totals.wins + excluded.wins,"
                " losses = checkpoint_totals.losses + excluded.losses,"
                " falls = checkpoint_totals.falls + excluded.falls",
                (run, ckpt, row["source"], row["episodes"], wins, losses, falls),
            )

    def write_ratings(self, run: str, body: dict[str, Any]) -> dict[str, int]:
        rows = _need(body, "ratings", list, "a list")
        parsed = []
        for r in rows:
            if not isinstance(r, dict):
                raise RequestError("each rating must be a map")
            values = [r.get(k) for k in ("rating", "rating_se", "elo", "nash_weight")]
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
                raise RequestError("rating, rating_se, elo and nash_weight must be finite numbers")
            ckpt = _need(r, "checkpoint_id", str)
            if not self._exists(ckpt):
                raise RequestError(f"unknown checkpoint {ckpt!r}")
            parsed.append((ckpt, *values))
        with self.request():
            self._ensure_run(run)
            snapshot = (self.db.query("SELECT MAX(snapshot) FROM ratings WHERE run = ?", (run,))[0][0] or 0) + 1
            now = time.time()
            self.db.executemany(
                "INSERT INTO ratings (run, snapshot, checkpoint_id, rating, rating_se, elo, nash_weight, computed_at)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                [(run, snapshot, *p, now) for p in parsed],
            )
        return {"snapshot": snapshot, "rows": len(parsed)}

    def forget_source(self, run: str, source: str) -> dict[str, int]:
        """Deletes every result of one source (`evaluation` or `training`) with its matrix cells
        and checkpoint totals, and, for `evaluation`, the ratings computed from them. Offline
        maintenance, not a league operation: for a league whose evaluation setting changed
        mid-run, so that the evaluator plays its matrix again under the new one. The
        checkpoints and their blobs stay."""
        if source not in SOURCES:
            raise RequestError(f"source must be one of {SOURCES}, got {source!r}")
        deleted = {}
        with self.request():
            for table in ("results", "matrix_cells", "checkpoint_totals"):
                deleted[table] = self.db.execute(f"DELETE FROM {table} WHERE run = ? AND source = ?",
                                                 (run, source)).rowcount
            if source == "evaluation":
                deleted["ratings"] = self.db.execute("DELETE FROM ratings WHERE run = ?", (run,)).rowcount
        return deleted

    # --- reads ---

    def apply(self, op: str, run: str, body: dict[str, Any], blob_chunk_bytes: int = 4 * 1024 * 1024):
        """One league operation (services/common/keys.LEAGUE_OPS) -> its result: the one
        dispatch that the service and the CLI's read-only file fallback share. Raises
        RequestError on an unknown op or a bad body."""
        if op == "register_checkpoint":
            return self.register_checkpoint(run, body)
        if op == "results":
            return self.report_results(run, body)
        if op == "ratings":
            return self.write_ratings(run, body)
        if op == "checkpoints":
            if "id" in body:
                return [self.checkpoint(_need(body, "id", str))]
            return self.list_checkpoints(run, body.get("role"))
        if op == "blob":
            return self.blob_chunk(body, blob_chunk_bytes)
        if op == "standings":
            return self.standings(run, body.get("role"), body.get("source"))
        if op == "matrix":
            return self.matrix(run, body.get("source"))
        if op == "matches":
            return self.matches(run, body.get("limit", 50), body.get("source"))
        raise RequestError(f"unknown operation {op!r}")

    def _exists(self, ckpt_id: str) -> bool:
        return bool(self.db.query("SELECT 1 FROM checkpoints WHERE id = ?", (ckpt_id,)))

    _CKPT_COLUMNS = ("id", "run", "role", "learner_step", "env_steps", "parent_id", "blob_sha256", "size", "created")

    def checkpoint(self, ckpt_id: str) -> dict[str, Any]:
        rows = self.db.query(f"SELECT {', '.join(self._CKPT_COLUMNS)} FROM checkpoints WHERE id = ?", (ckpt_id,))
        if not rows:
            raise RequestError(f"unknown checkpoint {ckpt_id!r}")
        return dict(zip(self._CKPT_COLUMNS, rows[0]))

    def list_checkpoints(self, run: str, role: str | None = None) -> list[dict[str, Any]]:
        if role is not None and role not in ROLES:
            raise RequestError(f"role must be predator or prey, got {role!r}")
        sql = f"SELECT {', '.join(self._CKPT_COLUMNS)} FROM checkpoints WHERE run = ?"
        params: list[Any] = [run]
        if role:
            sql += " AND role = ?"
            params.append(role)
        sql += " ORDER BY role, learner_step"
        return [dict(zip(self._CKPT_COLUMNS, r)) for r in self.db.query(sql, params)]

    def blob_chunk(self, body: dict[str, Any], max_chunk: int) -> dict[str, Any]:
        ckpt = self.checkpoint(_need(body, "checkpoint_id", str))
        offset = body.get("offset", 0)
        length = body.get("length", max_chunk)
        if not isinstance(offset, int) or not isinstance(length, int) or offset < 0 or length <= 0:
            raise RequestError("offset must be >= 0 and length > 0")
        try:
            data = self.blobs.get(ckpt["blob_sha256"])  # verified on every read
        except BlobError as err:
            raise RequestError(str(err)) from err
        length = min(length, max_chunk)
        return {"sha256": ckpt["blob_sha256"], "size": len(data), "offset": offset, "data": data[offset : offset + length]}

    def standings(self, run: str, role: str | None = None, source: str | None = None) -> list[dict[str, Any]]:
        if role is not None and role not in ROLES:
            raise RequestError(f"role must be predator or prey, got {role!r}")
        if source is not None and source not in SOURCES:
            raise RequestError(f"source must be training or evaluation, got {source!r}")
        params: list[Any] = [run]
        source_filter = ""
        if source:
            source_filter = " AND t.source = ?"
            params.append(source)
        totals = self.db.query(
            "SELECT t.checkpoint_id, SUM(t.games), SUM(t.wins), SUM(t.losses), SUM(t.falls)"
            f" FROM checkpoint_totals t WHERE t.run = ?{source_filter} GROUP BY t.checkpoint_id",
            params,
        )
        by_id = {r[0]: tuple(int(v) for v in r[1:]) for r in totals}  # PostgreSQL SUMs are Decimal
        snapshot = self.db.query("SELECT MAX(snapshot) FROM ratings WHERE run = ?", (run,))[0][0]
        ratings = {}
        if snapshot is not None:
            for r in self.db.query(
                "SELECT checkpoint_id, rating, rating_se, elo, nash_weight FROM ratings WHERE run = ? AND snapshot = ?",
                (run, snapshot),
            ):
                ratings[r[0]] = r[1:]
        rows = []
        for ckpt in self.list_checkpoints(run, role):
            games, wins, losses, falls = by_id.get(ckpt["id"], (0, 0, 0, 0))
            decided = wins + losses
            rating = ratings.get(ckpt["id"])
            rows.append({
                "checkpoint_id": ckpt["id"], "role": ckpt["role"], "learner_step": ckpt["learner_step"],
                "env_steps": ckpt["env_steps"], "games": games, "wins": wins, "losses": losses, "falls": falls,
                "win_rate": wins / decided if decided else None,
                "rating": rating[0] if rating else None, "rating_se": rating[1] if rating else None,
                "elo": rating[2] if rating else None, "nash_weight": rating[3] if rating else None,
            })
        rows.sort(key=lambda r: (r["role"], -(r["rating"] if r["rating"] is not None else -math.inf),
                                 -(r["win_rate"] if r["win_rate"] is not None else -1), -r["learner_step"]))
        return rows

    def matrix(self, run: str, source: str | None = None) -> dict[str, Any]:
        params: list[Any] = [run]
        source_filter = ""
        if source:
            if source not in SOURCES:
                raise RequestError(f"source must be training or evaluation, got {source!r}")
            source_filter = " AND source = ?"
            params.append(source)
        cells = self.db.query(
            f"SELECT predator_ckpt, prey_ckpt, {', '.join(f'SUM({c})' for c in OUTCOMES)}, SUM(episodes)"
            f" FROM matrix_cells WHERE run = ?{source_filter}"
            " GROUP BY predator_ckpt, prey_ckpt",
            params,
        )
        predators = [c["id"] for c in self.list_checkpoints(run, "predator")]
        preys = [c["id"] for c in self.list_checkpoints(run, "prey")]
        return {
            "predators": predators,
            "preys": preys,
            "outcomes": list(OUTCOMES),
            # pred, prey, 5 outcome counts, episodes (int(): PostgreSQL SUMs are Decimal)
            "cells": [[c[0], c[1], *(int(v) for v in c[2:8])] for c in cells],
        }

    _MATCH_COLUMNS = ("result_id", "predator_ckpt", "prey_ckpt", *OUTCOMES, "episodes", "mean_time_to_capture",
                      "source", "seeds", "sim_version", "recording", "created")

    def matches(self, run: str, limit: int = 50, source: str | None = None) -> list[dict[str, Any]]:
        if not isinstance(limit, int) or not 1 <= limit <= 10_000:
            raise RequestError("limit must be 1..10000")
        params: list[Any] = [run]
        sql = f"SELECT {', '.join(self._MATCH_COLUMNS)} FROM results WHERE run = ?"
        if source:
            sql += " AND source = ?"
            params.append(source)
        sql += " ORDER BY created DESC, result_id LIMIT ?"
        params.append(limit)
        rows = [dict(zip(self._MATCH_COLUMNS, r)) for r in self.db.query(sql, params)]
        for r in rows:
            r["seeds"] = json.loads(r["seeds"])
        return rows
