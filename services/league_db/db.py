"""Database connection and versioned migrations; one SQL dialect for SQLite and PostgreSQL.

The SQL below is the common subset of both: TEXT / BIGINT / DOUBLE PRECISION columns, text
primary keys (no AUTOINCREMENT vs SERIAL), `INSERT ... ON CONFLICT` upserts with `excluded.`.
Statements are written with `?` placeholders and translated to `%s` for psycopg.

URLs: `sqlite:///relative/or/absolute/path.db` (the embedded default) or
`postgresql://user@host:port/dbname`.
"""

from __future__ import annotations

import pathlib
import sqlite3
from typing import Any, Iterable, Sequence

MIGRATIONS: tuple[tuple[int, str, tuple[str, ...]], ...] = (
    (
        1,
        "runs, checkpoints, results, matrix cells, per-checkpoint totals, ratings snapshots",
        (
            """CREATE TABLE runs (
                run TEXT PRIMARY KEY,
                created DOUBLE PRECISION NOT NULL
            )""",
            """CREATE TABLE checkpoints (
                id TEXT PRIMARY KEY,
                run TEXT NOT NULL REFERENCES runs (run),
                role TEXT NOT NULL CHECK (role IN ('predator', 'prey')),
                learner_step BIGINT NOT NULL,
                env_steps BIGINT NOT NULL,
                parent_id TEXT,
                blob_sha256 TEXT NOT NULL,
                size BIGINT NOT NULL,
                created DOUBLE PRECISION NOT NULL,
                UNIQUE (run, role, learner_step)
            )""",
            "CREATE INDEX checkpoints_by_run ON checkpoints (run, role, learner_step)",
            """CREATE TABLE results (
                result_id TEXT PRIMARY KEY,
                run TEXT NOT NULL REFERENCES runs (run),
                predator_ckpt TEXT NOT NULL REFERENCES checkpoints (id),
                prey_ckpt TEXT NOT NULL REFERENCES checkpoints (id),
                caught BIGINT NOT NULL,
                safe_zone BIGINT NOT NULL,
                timeout BIGINT NOT NULL,
                pred_fell BIGINT NOT NULL,
                prey_fell BIGINT NOT NULL,
                episodes BIGINT NOT NULL,
                mean_time_to_capture DOUBLE PRECISION,
                source TEXT NOT NULL CHECK (source IN ('training', 'evaluation')),
                seeds TEXT NOT NULL,
                sim_version TEXT NOT NULL,
                recording TEXT,
                created DOUBLE PRECISION NOT NULL
            )""",
            "CREATE INDEX results_by_run ON results (run, created)",
            # Aggregates kept up to date in the same transaction as each result, so standings
            # and the matrix never scan the results table.
            """CREATE TABLE matrix_cells (
                run TEXT NOT NULL,
                predator_ckpt TEXT NOT NULL,
                prey_ckpt TEXT NOT NULL,
                source TEXT NOT NULL,
                caught BIGINT NOT NULL,
                safe_zone BIGINT NOT NULL,
                timeout BIGINT NOT NULL,
                pred_fell BIGINT NOT NULL,
                prey_fell BIGINT NOT NULL,
                episodes BIGINT NOT NULL,
                capture_time_sum DOUBLE PRECISION NOT NULL,
                PRIMARY KEY (run, predator_ckpt, prey_ckpt, source)
            )""",
            """CREATE TABLE checkpoint_totals (
                run TEXT NOT NULL,
                checkpoint_id TEXT NOT NULL,
                source TEXT NOT NULL,
                games BIGINT NOT NULL,
                wins BIGINT NOT NULL,
                losses BIGINT NOT NULL,
                falls BIGINT NOT NULL,
                PRIMARY KEY (run, checkpoint_id, source)
            )""",
            """CREATE TABLE ratings (
                run TEXT NOT NULL,
                snapshot BIGINT NOT NULL,
                checkpoint_id TEXT NOT NULL,
                rating DOUBLE PRECISION NOT NULL,
                rating_se DOUBLE PRECISION NOT NULL,
                elo DOUBLE PRECISION NOT NULL,
                nash_weight DOUBLE PRECISION NOT NULL,
                computed_at DOUBLE PRECISION NOT NULL,
                PRIMARY KEY (run, snapshot, checkpoint_id)
            )""",
        ),
    ),
)
SCHEMA_VERSION = MIGRATIONS[-1][0]


class Database:
    """A single connection, used from one thread (the league_db worker or a CLI read)."""

    def __init__(self, url: str, read_only: bool = False):
        self.url = url
        if url.startswith("sqlite:///"):
            self.kind = "sqlite"
            path = pathlib.Path(url[len("sqlite:///"):])
            if read_only:
                if not path.is_file():
                    raise FileNotFoundError(f"no league database at {path}")
                self.conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, isolation_level=None)
            else:
                path.parent.mkdir(parents=True, exist_ok=True)
                self.conn = sqlite3.connect(str(path), isolation_level=None, timeout=30.0)
                # WAL: readers never block the writer; FULL: a commit is on disk before we
                # acknowledge it (group commit in the service keeps that cheap).
                self.conn.execute("PRAGMA journal_mode=WAL")
                self.conn.execute("PRAGMA synchronous=FULL")
            self.conn.execute("PRAGMA foreign_keys=ON")
        elif url.startswith(("postgresql://", "postgres://")):
            import psycopg

            self.kind = "postgresql"
            self.conn = psycopg.connect(url, autocommit=True)
            if read_only:
                self.conn.execute("SET default_transaction_read_only = on")
        else:
            raise ValueError(f"league_db url must start with sqlite:/// or postgresql://, got {url!r}")

    def _sql(self, sql: str) -> str:
        return sql.replace("?", "%s") if self.kind == "postgresql" else sql

    def execute(self, sql: str, params: Sequence[Any] = ()):
        return self.conn.execute(self._sql(sql), tuple(params))

    def executemany(self, sql: str, rows: Iterable[Sequence[Any]]):
        cur = self.conn.cursor()
        cur.executemany(self._sql(sql), [tuple(r) for r in rows])
        return cur

    def query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
        return list(self.execute(sql, params).fetchall())

    def begin(self):
        self.conn.execute("BEGIN IMMEDIATE" if self.kind == "sqlite" else "BEGIN")

    def commit(self):
        self.conn.execute("COMMIT")

    def rollback(self):
        self.conn.execute("ROLLBACK")

    def migrate(self) -> int:
        """Applies the migrations this database has not seen; returns the schema version."""
        self.execute("CREATE TABLE IF NOT EXISTS schema_version (version BIGINT PRIMARY KEY, description TEXT NOT NULL)")
        done = {row[0] for row in self.query("SELECT version FROM schema_version")}
        for version, description, statements in MIGRATIONS:
            if version in done:
                continue
            self.begin()
            try:
                for statement in statements:
                    self.execute(statement)
                self.execute("INSERT INTO schema_version (version, description) VALUES (?, ?)", (version, description))
                self.commit()
            except Exception:
                self.rollback()
                raise
        newest = max(done | {v for v, _, _ in MIGRATIONS})
        if newest > SCHEMA_VERSION:
            raise RuntimeError(f"database schema {newest} is newer than this code ({SCHEMA_VERSION})")
        return newest

    def columns(self, table: str) -> list[str]:
        """A table's column names (both dialects: an empty select's description)."""
        return [d[0] for d in self.execute(f"SELECT * FROM {table} LIMIT 0").description]

    def close(self):
        self.conn.close()
