"""The league_db service: the Zenoh hub (router) and the durable store behind queryables.

    pounce service league-db --config deploy/profiles/local.toml

Every request is a versioned msgpack map (services/common/codec.py); every reply is `{"ok":
true, "result": ...}` or `{"ok": false, "error": ..., "kind": ...}`. One worker thread owns the
database connection: it drains the request queue, applies the writes of everything queued in
one transaction (a savepoint per request, so a bad request never spoils its neighbours), commits
once, then replies. Acknowledged therefore means durable, and group commit keeps it fast.
Malformed requests are answered with an error, counted per kind and logged once per kind.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import queue
import signal
import threading
import time
from typing import Any

import zenoh

from services.common import codec, keys
from services.common.config import RunSection, command_overrides, load_sections
from services.common.plumbing import Rejections
from services.common.zenoh_session import HUB_ENDPOINT, ZenohConfig, open_session
from services.league_db.store import LeagueStore, RequestError

log = logging.getLogger("pounce.league_db")

WRITE_OPS = {"register_checkpoint", "results", "ratings"}


@dataclasses.dataclass(frozen=True)
class LeagueDbConfig:
    db_url: str = "sqlite:///runs/league/league.sqlite"
    blob_dir: str = "runs/league/blobs"
    endpoint: str = HUB_ENDPOINT
    """The hub endpoint this router listens on (loopback by default)."""
    connect: tuple[str, ...] = ()
    """Other routers to connect to (several hosts)."""
    max_request_bytes: int = 64 * 1024 * 1024
    blob_chunk_bytes: int = 4 * 1024 * 1024
    max_batch: int = 256
    """Requests applied in one transaction at most."""




@dataclasses.dataclass(frozen=True)
class ServiceFile:
    """The parts of a profile this service (and the league CLI) reads."""

    run: RunSection = RunSection()
    league_db: LeagueDbConfig = LeagueDbConfig()
    zenoh: ZenohConfig = ZenohConfig()
    """Only its credentials are used: league_db is a router on league_db.endpoint."""


def load_service_file(path, overrides=None) -> ServiceFile:
    return load_sections(ServiceFile, path, overrides)


class LeagueDbService:
    def __init__(self, cfg: LeagueDbConfig, instance: str = "0", zenoh_cfg: ZenohConfig = ZenohConfig()):
        self.cfg = cfg
        self.zenoh = zenoh_cfg
        self.instance = instance
        self.rejected = Rejections("league_db")
        self.handled: dict[str, int] = {}
        self.requests: queue.Queue = queue.Queue(maxsize=10_000)
        self.stopping = threading.Event()
        self.ready = threading.Event()
        self.worker = threading.Thread(target=self._work, name="league-db-worker", daemon=True)

    # --- Zenoh side (callbacks run on Zenoh threads: decode, then hand to the worker) ---

    def _on_query(self, op: str, query: zenoh.Query):
        try:
            run = keys.run_of(query.key_expr)
            payload = query.payload.to_bytes() if query.payload is not None else codec.encode({})
            body = codec.decode(payload, max_bytes=self.cfg.max_request_bytes)
        except (codec.BadMessage, ValueError) as err:
            kind = getattr(err, "kind", "bad_key")
            self.rejected(kind, str(err))
            query.reply_err(codec.error(str(err), kind))
            return
        try:
            self.requests.put_nowait((op, run, body, query))
        except queue.Full:
            self.rejected("overloaded", "request queue full")
            query.reply_err(codec.error("league_db is overloaded, retry", "overloaded"))

    # --- the worker: owns the store ---

    def _work(self):
        store = LeagueStore(self.cfg.db_url, self.cfg.blob_dir)
        self.ready.set()
        try:
            while not self.stopping.is_set() or not self.requests.empty():
                try:
                    first = self.requests.get(timeout=0.1)
                except queue.Empty:
                    continue
                batch = [first]
                while len(batch) < self.cfg.max_batch:
                    try:
                        batch.append(self.requests.get_nowait())
                    except queue.Empty:
                        break
                self._apply(store, batch)
        finally:
            store.close()

    def _apply(self, store: LeagueStore, batch):
        replies = []
        writes = [item for item in batch if item[0] in WRITE_OPS]
        reads = [item for item in batch if item[0] not in WRITE_OPS]
        if writes:
            try:
                with store.transaction():
                    for op, run, body, query in writes:
                        replies.append((query, *self._run_op(store, op, run, body)))
            except Exception as err:  # the commit itself failed: nothing of the batch is acknowledged
                log.exception("commit failed")
                replies = [(q, False, codec.error(f"commit failed: {err}", "internal")) for _, _, _, q in writes]
        for op, run, body, query in reads:
            replies.append((query, *self._run_op(store, op, run, body)))
        for query, good, payload in replies:
            try:
                if good:
                    query.reply(query.key_expr, payload)
                else:
                    query.reply_err(payload)
            except Exception:  # the querier went away: nothing to do
                pass
            finally:
                query.drop()

    def _run_op(self, store: LeagueStore, op: str, run: str, body: dict[str, Any]) -> tuple[bool, bytes]:
        try:
            result = store.apply(op, run, body, self.cfg.blob_chunk_bytes)
        except RequestError as err:
            self.rejected("bad_request", str(err))
            return False, codec.error(str(err), "bad_request")
        except Exception as err:
            log.exception("%s failed", op)
            return False, codec.error(f"{op} failed: {err}", "internal")
        self.handled[op] = self.handled.get(op, 0) + 1  # only the worker thread writes it
        return True, codec.ok(result)

    # --- lifecycle ---

    def serve(self, on_ready=None):
        zcfg = self.zenoh.as_router(listen=(self.cfg.endpoint,), connect=self.cfg.connect)
        self.worker.start()
        self.ready.wait()
        session = open_session(zcfg)
        queryables = [
            session.declare_queryable(keys.league_any_run(op), lambda q, op=op: self._on_query(op, q))
            for op in keys.LEAGUE_OPS
        ]
        token = session.liveliness().declare_token(keys.alive_any_run("league_db", self.instance))
        log.info("league_db serving on %s (db %s)", self.cfg.endpoint, self.cfg.db_url)
        if on_ready:
            on_ready()
        try:
            while not self.stopping.is_set():
                self.stopping.wait(0.2)
        finally:
            # Undeclare before close (zenoh-python #434), then let the worker finish the queue.
            token.undeclare()
            for q in queryables:
                q.undeclare()
            self.stopping.set()
            self.worker.join(timeout=30)
            session.close()
            log.info("league_db stopped; handled %s, rejected %s", self.handled, self.rejected.snapshot())

    def stop(self, *_):
        self.stopping.set()


def main(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    file = load_service_file(args.config, command_overrides(args, {
        "league_db.db_url": getattr(args, "db_url", None),
        "league_db.endpoint": getattr(args, "endpoint", None),
        "league_db.blob_dir": getattr(args, "blob_dir", None),
    }))
    service = LeagueDbService(file.league_db, instance=str(os.getpid()), zenoh_cfg=file.zenoh)
    signal.signal(signal.SIGTERM, service.stop)
    signal.signal(signal.SIGINT, service.stop)
    ready_file = getattr(args, "ready_file", None)

    def on_ready():
        if ready_file:
            with open(ready_file, "w") as f:
                f.write(f"{os.getpid()} {time.time()}\n")

    service.serve(on_ready)
    return 0
