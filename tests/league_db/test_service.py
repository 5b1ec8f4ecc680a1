"""The league_db service over Zenoh: concurrent writers, kill -9 mid-storm, bad input, the CLI."""

import json
import os
import subprocess
import sys
import time

import msgpack
import pytest

from services.common import codec, keys
from services.common.league_client import LeagueClient, LeagueError
from services.common.zenoh_session import ZenohConfig, open_session
from services.league_db.store import LeagueStore

from .conftest import ROOT, ServiceProcess
from .writer import stored_result_ids


@pytest.fixture
def client(service):
    session = open_session(ZenohConfig(connect=(service.endpoint,)))
    yield LeagueClient(session, "t", timeout_s=20.0)
    session.close()


def two_checkpoints(client):
    pred = client.register_checkpoint("predator", 1, 100, b"P" * 5000)["id"]
    prey = client.register_checkpoint("prey", 1, 100, b"Y" * 5000)["id"]
    return pred, prey


def start_writers(service, pred, prey, tmp_path, n, batches, batch_size, retry_each=False):
    procs = []
    for w in range(n):
        cmd = [sys.executable, "-m", "tests.league_db.writer", service.endpoint, "t", pred, prey, f"w{w}",
               str(batches), str(batch_size), str(tmp_path / f"ack{w}.txt")]
        procs.append(subprocess.Popen(cmd + (["--retry-each"] if retry_each else []), cwd=ROOT))
    return procs


def acked(tmp_path, n):
    ids = []
    for w in range(n):
        path = tmp_path / f"ack{w}.txt"
        if path.exists():
            ids += path.read_text().split()
    return ids


def store_of(service):
    text = service.profile.read_text()
    url = text.split('db_url = "')[1].split('"')[0]
    return LeagueStore(url, str(service.tmp / "blobs"))


def test_concurrent_writers_lose_nothing_and_count_nothing_twice(service, client, tmp_path):
    pred, prey = two_checkpoints(client)
    procs = start_writers(service, pred, prey, tmp_path, n=4, batches=25, batch_size=8, retry_each=True)
    assert [p.wait(timeout=240) for p in procs] == [0, 0, 0, 0]
    ids = acked(tmp_path, 4)
    assert len(ids) == len(set(ids)) == 4 * 25 * 8
    matrix = client.matrix()
    store = store_of(service)
    try:
        assert stored_result_ids(store, "t") == set(ids)
        expected_episodes = sum(r[9] for r in store.db.query("SELECT * FROM results WHERE run = 't'"))
    finally:
        store.close()
    assert matrix["cells"][0][-1] == expected_episodes


def test_kill_9_during_a_write_storm_keeps_every_acknowledged_result(service, client, tmp_path):
    pred, prey = two_checkpoints(client)
    procs = start_writers(service, pred, prey, tmp_path, n=3, batches=400, batch_size=5)
    deadline = time.monotonic() + 60
    while len(acked(tmp_path, 3)) < 300 and time.monotonic() < deadline:
        time.sleep(0.02)
    before = set(acked(tmp_path, 3))
    service.kill9()  # mid-storm: writers keep retrying while it is down
    assert len(before) >= 300
    time.sleep(0.5)
    service.start()
    assert [p.wait(timeout=300) for p in procs] == [0, 0, 0]
    ids = acked(tmp_path, 3)
    assert len(ids) == len(set(ids)) == 3 * 400 * 5
    store = store_of(service)
    try:
        stored = stored_result_ids(store, "t")
        assert before <= stored and set(ids) == stored  # nothing acknowledged lost
        episodes = sum(r[0] for r in store.db.query("SELECT episodes FROM results WHERE run = 't'"))
        cell = store.matrix("t")["cells"][0]
        assert cell[-1] == episodes  # aggregates match the rows exactly: nothing doubled
        if store.db.kind == "sqlite":
            assert store.db.query("PRAGMA integrity_check") == [("ok",)]
    finally:
        store.close()


def _raw_get(session, key, payload):
    replies = list(session.get(key, payload=payload, timeout=10))
    assert len(replies) == 1
    reply = replies[0]
    assert reply.err is not None, "a bad request must get an error reply"
    return codec.decode(reply.err.payload.to_bytes())


def test_bad_requests_get_clear_errors_and_the_service_keeps_running(service, client):
    session = client.session
    key = keys.league("t", "results")
    assert _raw_get(session, key, b"\xc1\xff garbage")["kind"] == "undecodable"
    assert _raw_get(session, key, msgpack.packb({"v": 99, "results": []}))["kind"] == "wrong_version"
    assert _raw_get(session, key, msgpack.packb([1, 2, 3]))["kind"] == "not_a_map"
    assert "unknown checkpoint" in _raw_get(session, keys.league("t", "checkpoints"), codec.encode({"id": "nope"}))["error"]
    with pytest.raises(LeagueError, match="must be predator or prey"):
        client.register_checkpoint("wolf", 1, 1, b"x")
    # Still serving, and nothing was written.
    assert client.checkpoints() == []
    assert service.proc.poll() is None


def test_oversized_request_is_rejected(tmp_path, db_url):
    svc = ServiceProcess(tmp_path, db_url)
    svc.profile.write_text(svc.profile.read_text() + "max_request_bytes = 1000\n")
    svc.start()
    try:
        session = open_session(ZenohConfig(connect=(svc.endpoint,)))
        try:
            err = _raw_get(session, keys.league("t", "register_checkpoint"),
                           codec.encode({"role": "prey", "learner_step": 1, "env_steps": 1, "blob": b"x" * 5000}))
            assert err["kind"] == "oversized"
        finally:
            session.close()
    finally:
        svc.stop()


def test_blob_round_trip_in_chunks(service, client):
    data = bytes(range(256)) * 40_000  # 10 MB: three 4 MB chunks
    ckpt = client.register_checkpoint("predator", 7, 700, data)
    assert client.fetch_blob(ckpt["id"]) == data


def pounce(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def test_cli_reads_through_the_service_and_from_the_file(service, client):
    pred, prey = two_checkpoints(client)
    client.report_results([{"result_id": "c1", "predator_ckpt": pred, "prey_ckpt": prey, "caught": 2,
                            "safe_zone": 0, "timeout": 2, "pred_fell": 0, "prey_fell": 1, "episodes": 5,
                            "source": "evaluation", "sim_version": "t"}])
    live = pounce("league", "standings", "--config", str(service.profile), "--json")
    assert live.returncode == 0, live.stderr
    rows = json.loads(live.stdout)
    assert {r["role"] for r in rows} == {"predator", "prey"}
    table = pounce("league", "matrix", "--config", str(service.profile))
    assert "via the league_db service" in table.stdout and "0.50/4" in table.stdout
    # --set overrides a profile key (another run: nothing in it yet) and is validated like the file.
    other = pounce("league", "standings", "--config", str(service.profile), "--set", "run.name=another", "--json")
    assert other.returncode == 0 and json.loads(other.stdout) == [], (other.stdout, other.stderr)
    wrong = pounce("league", "standings", "--config", str(service.profile), "--set", "league_db.no_such_key=1")
    assert wrong.returncode == 2 and "no_such_key" in wrong.stderr, wrong.stderr
    version = pounce("--version")
    assert version.returncode == 0 and version.stdout.startswith("pounce ") and "pounce-sim-1" in version.stdout
    service.stop()
    offline = pounce("league", "standings", "--config", str(service.profile))
    if "sqlite" in service.profile.read_text():
        assert offline.returncode == 0, offline.stderr
        assert "read from the database file" in offline.stdout and pred in offline.stdout
    else:
        assert offline.returncode == 0, offline.stderr
    for sub in ("checkpoints", "matches"):
        out = pounce("league", sub, "--config", str(service.profile), "--json")
        assert out.returncode == 0 and json.loads(out.stdout)
    # From another directory, with the profile named relative to it: the same answer.
    elsewhere = subprocess.run([sys.executable, "-m", "services.cli", "league", "checkpoints", "--json", "--config",
                                service.profile.name], cwd=service.profile.parent, capture_output=True, text=True,
                               timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert elsewhere.returncode == 0, elsewhere.stderr
    assert {c["id"] for c in json.loads(elsewhere.stdout)} == {pred, prey}
