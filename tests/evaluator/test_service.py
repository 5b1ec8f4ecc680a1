"""The evaluator service on CPU with a tiny batch: results in the matrix, ratings in the
standings, a matchmaking queryable that survives garbage, and a restart that picks up its round."""

import json
import pathlib
import signal
import subprocess
import sys
import time

import jax
import pytest

from services.common import checkpoint, codec, keys
from services.common.league_client import LeagueClient
from services.common.plumbing import query_status
from services.common.zenoh_session import ZenohConfig, open_session
from services.learner import ppo
from sim import make_env
from sim.networks import PolicyNetworks
from tests.league_db.conftest import ROOT, ServiceProcess

RUN = "t"


@pytest.fixture(scope="module")
def league(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evaluator")
    service = ServiceProcess(tmp, f"sqlite:///{tmp}/league.sqlite").start()
    service.profile.write_text(service.profile.read_text() + f"""
[zenoh]
connect = ["{service.endpoint}"]
[evaluator]
cells_per_round = 2
episodes_per_cell = 2
spread = 2
steps_per_check = 25
deterministic = true  # untrained policies' sampled actions fall: mean actions leave decided games to rate
state_dir = "{tmp}/evaluator"
metrics_path = "{tmp}/evaluator/metrics.jsonl"
tensorboard_dir = "{tmp}/tensorboard/evaluator"
recordings_dir = "{tmp}/recordings"
record_every = 2
[matchmaking]
refresh_s = 0.5
""")
    session = open_session(ZenohConfig(connect=(service.endpoint,)))
    client = LeagueClient(session, RUN)
    env = make_env("flat", obs="privileged", num_envs=1)
    networks = PolicyNetworks(env.obs_size["actor"], env.obs_size["critic"], env.action_size)
    ids = {}
    for role in ("predator", "prey"):
        parent = None
        for step in (10, 20):
            state = ppo.init_learner(networks, ppo.PPOConfig(), jax.random.PRNGKey(step + len(role)))
            blob = checkpoint.to_bytes(state, {"role": role, "update_step": step})
            parent = client.register_checkpoint(role, step, step * 100, blob, parent)["id"]
            ids.setdefault(role, []).append(parent)
    yield service, session, client, ids, tmp
    session.close()
    service.stop()


def pounce(service, *args, timeout=300):
    return subprocess.run([sys.executable, "-m", "services.cli", *args, "--config", str(service.profile)],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_two_rounds_fill_the_2x2_matrix_and_rate_every_checkpoint(league):
    service, _, client, ids, tmp = league
    done = pounce(service, "service", "evaluator", "--rounds", "2")
    assert done.returncode == 0, done.stderr[-3000:]
    matrix = client.matrix(source="evaluation")
    cells = {(c[0], c[1]): c for c in matrix["cells"]}
    assert set(cells) == {(p, q) for p in ids["predator"] for q in ids["prey"]}  # new ones first, no repeats
    for c in cells.values():
        assert c[-1] == 2 and sum(c[2:7]) == 2  # two episodes each, every one ended
    shown = pounce(service, "league", "matrix", "--source", "evaluation")
    assert shown.returncode == 0 and "prey win rate" in shown.stdout
    assert shown.stdout.count("/2") == 4, shown.stdout  # every cell: rate / 2 decided games
    standings = client.standings()
    assert {r["checkpoint_id"] for r in standings} == set(ids["predator"] + ids["prey"])
    for r in standings:
        assert r["rating"] is not None and r["rating_se"] > 0 and 0 <= r["nash_weight"] <= 1 and r["elo"] > 0
    for role in ("predator", "prey"):
        assert sum(r["nash_weight"] for r in standings if r["role"] == role) == pytest.approx(1.0)
    text = pounce(service, "league", "standings")
    assert "±" in text.stdout and "nash_weight" in text.stdout
    results = client.matches(source="evaluation")
    assert all(r["seeds"][:2] in ([0, 0], [0, 1]) for r in results) and len(results) == 4
    assert json.loads((tmp / "evaluator" / "state.json").read_text())["round"] == 2
    # The evaluator's curves: one line per round with the Nash value and each role's rating curve.
    rows = [json.loads(line) for line in (tmp / "evaluator" / "metrics.jsonl").read_text().splitlines()]
    assert [r["round"] for r in rows] == [1, 2]
    for r in rows:
        assert 0 <= r["nash_value"] <= 1 and r["checkpoints/predator"] == 2
        for role in ("predator", "prey"):
            assert r[f"latest/{role}/checkpoint"] == ids[role][-1]
            assert r[f"best/{role}/checkpoint"] in ids[role] and r[f"latest/{role}/rating_se"] > 0
    assert any(p.name.startswith("events.out.tfevents") for p in (tmp / "tensorboard" / "evaluator").iterdir())
    # round 0 was recorded (record_every = 2): one MCAP file, listed with its match
    recorded = [r for r in results if r["recording"]]
    assert len(recorded) == 1 and pathlib.Path(recorded[0]["recording"]).is_file()
    assert recorded[0]["recording"].startswith(str(tmp / "recordings"))


def test_a_full_matrix_is_not_replayed_until_a_new_checkpoint_arrives(league):
    from services.evaluator.service import Evaluator, load_evaluator_file

    service, _, client, ids, tmp = league
    before = client.matrix(source="evaluation")["cells"]
    assert before and all(c[-1] == 2 for c in before)  # the test above filled every cell with 2 episodes
    evaluator = Evaluator(load_evaluator_file(service.profile, {"evaluator.max_episodes_per_cell": 2,
                                                                "evaluator.state_dir": str(tmp / "full")}))
    assert evaluator.play_round(client) is None and evaluator.play_round(client) is None
    assert evaluator.counters["idle_full_matrix"] == 2 and evaluator.counters["rounds"] == 0
    assert evaluator.runner is None  # nothing to play: not even compiled
    assert client.matrix(source="evaluation")["cells"] == before


def test_matchmaking_answers_survives_garbage_and_a_restart_resumes_the_round(league):
    service, session, client, ids, tmp = league
    log = open(tmp / "evaluator.log", "ab")
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "service", "evaluator", "--config",
                             str(service.profile)], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        picks = []
        deadline = time.monotonic() + 240
        while len(picks) < 40 and time.monotonic() < deadline:
            for reply in session.get(keys.match(RUN, "predator"), payload=codec.encode({"actor_id": "x"}), timeout=2):
                if reply.ok is not None:
                    picks.append(codec.decode(reply.ok.payload.to_bytes())["result"])
            if not picks:
                time.sleep(0.5)
        assert len(picks) >= 40, "the evaluator's matchmaking never answered"
        kinds = {p["kind"] for p in picks}
        assert "same_era" in kinds and "pfsp" in kinds
        sha = {c["id"]: c["blob_sha256"] for c in client.checkpoints()}
        for p in picks:
            assert p["opponent"] == "latest" or (p["opponent"] in ids["prey"] and p["sha256"] == sha[p["opponent"]])
        errors = 0
        for garbage in (b"\x00garbage", codec.encode({"actor_id": "x"})[:-1] + b"\xc1", b"\x81\xa1v\x63"):
            for reply in session.get(keys.match(RUN, "prey"), payload=garbage, timeout=5):
                errors += reply.err is not None
        assert errors == 3
        statuses = [s for s in query_status(session, keys.status_any(RUN)) if s["service"] == "evaluator"]
        assert statuses and sum(v for k, v in statuses[0]["counters"].items() if k.startswith("rejected/")) == 3
        assert proc.poll() is None
        deadline = time.monotonic() + 120
        while json.loads((tmp / "evaluator" / "state.json").read_text())["round"] < 3:
            assert time.monotonic() < deadline, "no round played after the restart"
            time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0
        log.close()
    ids_seen = {r["result_id"] for r in client.matches(source="evaluation", limit=1000)}
    assert any(":r2:" in r for r in ids_seen)  # the third round carried on from the saved counter
