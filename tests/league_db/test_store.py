"""The store on SQLite and on a real PostgreSQL: registration, idempotent results, queries."""

import sqlite3

import pytest

from services.league_db.blobs import BlobError
from services.league_db.store import LeagueStore, RequestError

from .writer import result, stored_result_ids


@pytest.fixture
def store(db_url, tmp_path):
    s = LeagueStore(db_url, str(tmp_path / "blobs"))
    yield s
    s.close()


def register(store, role, step, data=None):
    return store.register_checkpoint("r", {"role": role, "learner_step": step, "env_steps": 10 * step,
                                           "blob": data or f"{role}{step}".encode() * 100})


def test_register_is_idempotent_and_refuses_other_bytes(store):
    a = register(store, "predator", 1)
    assert register(store, "predator", 1) == a  # a retry gets the same answer
    with pytest.raises(RequestError, match="other bytes"):
        register(store, "predator", 1, b"different")
    assert [c["id"] for c in store.list_checkpoints("r")] == [a["id"]]
    assert store.blobs.get(a["blob_sha256"]) == b"predator1" * 100


def test_results_are_counted_once(store):
    pred, prey = register(store, "predator", 1)["id"], register(store, "prey", 1)["id"]
    rows = [result(f"x{i}", pred, prey, i) for i in range(10)]  # caught = i % 3, one timeout each
    assert store.report_results("r", {"results": rows}) == {"accepted": 10, "duplicates": 0}
    assert store.report_results("r", {"results": rows}) == {"accepted": 0, "duplicates": 10}
    cells = store.matrix("r")["cells"]
    # caught: 0+1+2+0+1+2+0+1+2+0 = 9; timeouts: 10; episodes: 19
    assert cells == [[pred, prey, 9, 0, 10, 0, 0, 19]]
    standings = {r["checkpoint_id"]: r for r in store.standings("r")}
    assert standings[pred]["wins"] == 9 and standings[pred]["losses"] == 10
    assert standings[prey]["win_rate"] == pytest.approx(10 / 19)


def test_a_bad_result_writes_nothing(store):
    pred, prey = register(store, "predator", 1)["id"], register(store, "prey", 1)["id"]
    good = result("ok1", pred, prey, 0)
    bad = dict(result("bad1", pred, prey, 0), episodes=99)
    with pytest.raises(RequestError, match="episodes"):
        store.report_results("r", {"results": [good, bad]})
    with pytest.raises(RequestError, match="unknown checkpoint"):
        store.report_results("r", {"results": [result("u1", "nope", prey, 0)]})
    with pytest.raises(RequestError, match="is a prey checkpoint"):
        store.report_results("r", {"results": [result("w1", prey, prey, 0)]})
    assert stored_result_ids(store, "r") == set()


def test_ratings_snapshots_feed_standings(store):
    pred = register(store, "predator", 1)["id"]
    assert store.write_ratings("r", {"ratings": [
        {"checkpoint_id": pred, "rating": 0.5, "rating_se": 0.1, "elo": 1210.0, "nash_weight": 1.0}]})["snapshot"] == 1
    row = store.standings("r", role="predator")[0]
    assert row["rating"] == 0.5 and row["nash_weight"] == 1.0


def test_forgetting_the_evaluation_games_keeps_training_and_checkpoints(store):
    pred, prey = register(store, "predator", 1)["id"], register(store, "prey", 1)["id"]
    evaluation = [dict(result(f"e{i}", pred, prey, i), source="evaluation") for i in range(4)]
    store.report_results("r", {"results": [result("t0", pred, prey, 1), *evaluation]})
    store.write_ratings("r", {"ratings": [
        {"checkpoint_id": pred, "rating": 0.5, "rating_se": 0.1, "elo": 1210.0, "nash_weight": 1.0}]})
    assert store.forget_source("r", "evaluation") == {"results": 4, "matrix_cells": 1, "checkpoint_totals": 2,
                                                       "ratings": 1}
    assert store.matrix("r", source="evaluation")["cells"] == []
    assert store.matrix("r", source="training")["cells"] == [[pred, prey, 1, 0, 1, 0, 0, 2]]
    assert store.standings("r", role="predator")[0]["rating"] is None
    assert len(store.list_checkpoints("r")) == 2
    # The evaluator's next games are new results again, not duplicates of the forgotten ones.
    assert store.report_results("r", {"results": evaluation[:1]}) == {"accepted": 1, "duplicates": 0}
    with pytest.raises(RequestError, match="source must be one of"):
        store.forget_source("r", "everything")


def test_every_league_op_goes_through_one_dispatch(store):
    pred = store.apply("register_checkpoint", "r", {"role": "predator", "learner_step": 1, "env_steps": 10,
                                                    "blob": b"p1"})
    assert store.apply("checkpoints", "r", {"role": "predator"}) == store.list_checkpoints("r", "predator") == [pred]
    assert store.apply("checkpoints", "r", {"id": pred["id"]}) == [pred]
    assert store.apply("blob", "r", {"checkpoint_id": pred["id"]})["data"] == b"p1"
    assert store.apply("standings", "r", {}) == store.standings("r")
    assert store.apply("matrix", "r", {}) == store.matrix("r")
    assert store.apply("matches", "r", {"limit": 5}) == store.matches("r", 5)
    with pytest.raises(RequestError, match="unknown operation 'drop_tables'"):
        store.apply("drop_tables", "r", {})


def test_corrupted_blob_is_detected(store):
    ckpt = register(store, "prey", 3)
    path = store.blobs.path(ckpt["blob_sha256"])
    data = bytearray(path.read_bytes())
    data[0] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(BlobError, match="corrupted"):
        store.blobs.get(ckpt["blob_sha256"])
    with pytest.raises(RequestError, match="corrupted"):
        store.blob_chunk({"checkpoint_id": ckpt["id"]}, 1 << 20)


def test_migrations_are_versioned_and_rerunnable(db_url, tmp_path):
    a = LeagueStore(db_url, str(tmp_path / "b"))
    assert a.db.migrate() == 1  # again: nothing to do
    a.close()
    if db_url.startswith("sqlite"):
        conn = sqlite3.connect(db_url[len("sqlite:///"):])
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert conn.execute("SELECT version FROM schema_version").fetchall() == [(1,)]
