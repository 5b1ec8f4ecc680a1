"""deploy/up on the local profile: a whole run on this CPU, then 20 SIGKILLs, then deploy/down.

One run for the module (its compiles dominate on 2 cores). The profile is local.toml with tiny
batches and everything written under the test's temporary folder.
"""

import json
import os
import pathlib
import random
import signal
import sqlite3
import statistics
import subprocess
import sys
import threading
import time
import tomllib

import pytest

from services.common import keys
from services.common.league_client import LeagueClient, LeagueError, LeagueUnavailable
from services.common.plumbing import query_status
from services.common.zenoh_session import ZenohConfig, open_session
from tests.league_db.conftest import ROOT, free_port

RUN = "e2e"
SERVICES = ("league_db", "learner_predator", "learner_prey", "actor_pool", "evaluator")


def tiny_league(tmp: pathlib.Path) -> str:
    """The league's sections at test size (4 envs, horizon 8, a checkpoint every 2 updates), its
    files under `tmp`: shared by the deploy tests of both engines."""
    return f"""
[env]
terrain = "flat"
obs = "privileged"
[learner]
checkpoint_every = 2
checkpoint_dir = "{tmp}/learner_{{role}}"
max_truncated = 8
max_policy_lag = 8
[actor_pool]
workers = 1
num_envs = 4
horizon = 8
max_truncated = 8
assignment_rollouts = 4
match_retry_s = 2.0
[evaluator]
cells_per_round = 2
episodes_per_cell = 2
steps_per_check = 25
state_dir = "{tmp}/evaluator"
recordings_dir = "{tmp}/recordings"
[matchmaking]
refresh_s = 1.0
[ppo]
minibatches = 4
"""


class Run:
    def __init__(self, tmp: pathlib.Path):
        self.tmp = tmp
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.endpoint = endpoint
        text = (ROOT / "deploy/profiles/local.toml").read_text()
        raw = tomllib.loads(text)
        assert set(raw) >= {"run", "deploy", "league_db", "zenoh", "learner", "actor_pool", "evaluator"}
        self.profile = tmp / "profile.toml"
        self.profile.write_text(f"""
[run]
name = "{RUN}"
[deploy]
services = {json.dumps(list(SERVICES))}
run_dir = "{tmp}/run"
backoff_initial_s = 0.5
backoff_max_s = 2.0
status_every_s = 15.0
[league_db]
db_url = "sqlite:///{tmp}/league.sqlite"
blob_dir = "{tmp}/blobs"
endpoint = "{endpoint}"
[zenoh]
connect = ["{endpoint}"]
""" + tiny_league(tmp))

    def deploy(self, command, *args, timeout=300):
        return subprocess.run([str(ROOT / "deploy" / command), "--profile", str(self.profile), *args], cwd=ROOT,
                              capture_output=True, text=True, timeout=timeout)

    def run_file(self):
        return json.loads((self.tmp / "run" / "run.json").read_text())

    def logs(self):
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-2500:]}"
                         for p in sorted((self.tmp / "run" / "logs").glob("*.log")))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    r = Run(tmp_path_factory.mktemp("deploy"))
    started = r.deploy("up", "--detach")
    assert started.returncode == 0, started.stderr + started.stdout
    r.session = open_session(ZenohConfig(connect=(r.endpoint,)))
    r.league = LeagueClient(r.session, RUN, timeout_s=30)
    yield r
    r.session.close()
    if r.run_file()["state"] != "stopped":
        r.deploy("down")


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return pathlib.Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1][0] != "Z"
    except OSError:
        return False


def wait_for(predicate, timeout_s, what, run, poll_s=0.5):
    """predicate()'s first truthy value (a league that is not answering yet counts as falsy);
    fails with `run.logs()` after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            value = predicate()
        except (LeagueError, LeagueUnavailable):
            value = None
        if value:
            return value
        time.sleep(poll_s)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}\n{run.logs()}")


def test_a_local_run_registers_checkpoints_fills_the_matrix_and_shows_standings(run):
    def enough():
        ckpts = run.league.checkpoints()
        per_role = {role: sum(c["role"] == role for c in ckpts) for role in ("predator", "prey")}
        cells = run.league.matrix(source="evaluation")["cells"]
        return min(per_role.values()) >= 2 and cells

    wait_for(enough, 900, ">= 2 checkpoints per role and evaluation results", run)
    standings = subprocess.run(
        [sys.executable, "-m", "services.cli", "league", "standings", "--config", str(run.profile), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert standings.returncode == 0, standings.stderr
    rows = json.loads(standings.stdout)
    assert {r["role"] for r in rows} == {"predator", "prey"}
    status = run.deploy("status", "--json")
    assert status.returncode == 0, status.stderr
    state = json.loads(status.stdout)
    assert state["supervisor_alive"] and all(s["alive"] for s in state["services"].values()), state
    # The warm-up milestones reach the deploy/up terminal (here its log, as it was detached).
    said = lambda: (run.tmp / "run" / "logs" / "supervisor.log").read_text()  # noqa: E731
    # Deploy gave each learner the actors' batch shape ([actor_pool]), and it compiled its update on
    # it while the actors compiled their rollout.
    for milestone in ("learner_predator: learner predator serving", "actor_pool: actor", "first checkpoint",
                      "learner_prey: learner prey: update compiled ahead for 1 x 8 x 4 agent-steps",
                      "learner_prey: learner prey: first update done in", "(its compile was ahead)",
                      "evaluator: evaluator compiled", "evaluator: round "):
        # (a round's line follows its results into the log: give it a moment)
        wait_for(lambda: milestone in said(), 60, f"the milestone {milestone!r} in the deploy/up output", run)


def answering(run, service):
    """Does the restarted service answer again (league_db: a query; others: their status)?"""
    if service == "league_db":
        try:
            LeagueClient(run.session, RUN, timeout_s=0.5).checkpoints()
            return True
        except (LeagueError, LeagueUnavailable):
            return False
    statuses = query_status(run.session, keys.status_any(RUN), timeout_s=0.5)
    if service.startswith("learner_"):
        return any(s["service"] == "learner" and s["role"] == service.split("_")[1] for s in statuses)
    return any(s["service"] == {"actor_pool": "actor", "evaluator": "evaluator"}[service] for s in statuses)


class ResultWriter(threading.Thread):
    """Reports uniquely-id'd results all through the faults and remembers which were acknowledged."""

    def __init__(self, run, predator, prey, run_name=RUN):
        super().__init__(daemon=True)
        self.client = LeagueClient(run.session, run_name, timeout_s=2.0)
        self.predator, self.prey = predator, prey
        self.acked: list[str] = []
        self.failed = 0
        self.stop = threading.Event()

    def run(self):
        n = 0
        while not self.stop.is_set():
            ids = [f"fault-test:{n}:{k}" for k in range(5)]
            n += 1
            batch = [{"result_id": i, "predator_ckpt": self.predator, "prey_ckpt": self.prey, "caught": 1,
                      "safe_zone": 0, "timeout": 1, "pred_fell": 0, "prey_fell": 0, "episodes": 2,
                      "source": "training", "sim_version": "test"} for i in ids]
            try:
                self.client.report_results(batch)
                self.acked += ids
            except (LeagueError, LeagueUnavailable):
                self.failed += 1  # not acknowledged: may or may not have landed, never counted twice
            time.sleep(0.1)


def test_twenty_sigkills_every_service_comes_back_and_nothing_is_lost(run):
    ckpts = run.league.checkpoints()
    predator = next(c["id"] for c in ckpts if c["role"] == "predator")
    prey = next(c["id"] for c in ckpts if c["role"] == "prey")
    writer = ResultWriter(run, predator, prey)
    writer.start()
    rng = random.Random(7)
    victims = ["league_db"] + [rng.choice(SERVICES) for _ in range(19)]
    rng.shuffle(victims)
    restart_s, answer_s = {s: [] for s in SERVICES}, {s: [] for s in SERVICES}
    resumed = {}
    try:
        for victim in victims:
            before = run.run_file()["services"][victim]
            had_checkpoint = victim.startswith("learner_") and any(
                (run.tmp / f"learner_{victim.split('_')[1]}").glob("step-*.ckpt"))
            os.kill(before["pid"], signal.SIGKILL)
            t0 = time.monotonic()

            def restarted():
                s = run.run_file()["services"][victim]
                return s["pid"] and s["pid"] != before["pid"] and _alive(s["pid"]) and s
            after = wait_for(restarted, 30, f"{victim} to restart", run)
            restart_s[victim].append(time.monotonic() - t0)
            assert after["restarts"] == before["restarts"] + 1
            wait_for(lambda: answering(run, victim), 180, f"{victim} to answer again", run)
            answer_s[victim].append(time.monotonic() - t0)
            if had_checkpoint:
                role = victim.split("_")[1]

                def resumed_from():
                    for s in query_status(run.session, keys.status_any(RUN), timeout_s=1.0):
                        if s["service"] == "learner" and s["role"] == role:
                            return s["counters"]["resumed_from_update"]
                resumed[victim] = wait_for(resumed_from, 60, f"{victim} status", run)
    finally:
        writer.stop.set()
        writer.join(timeout=60)
    everything = [x for v in restart_s.values() for x in v]
    answers = [x for v in answer_s.values() for x in v]
    print(f"\nfault test: {len(victims)} SIGKILLs: " + ", ".join(f"{s} x{len(restart_s[s])}" for s in SERVICES))
    print(f"  restarted (new pid running): median {statistics.median(everything):.2f} s, max {max(everything):.2f} s")
    print(f"  answering again: median {statistics.median(answers):.2f} s, max {max(answers):.2f} s; "
          + ", ".join(f"{s} max {max(v):.1f} s" for s, v in answer_s.items() if v))
    print(f"  learners resumed from update: {resumed}")
    print(f"  results acknowledged during the faults: {len(writer.acked)} ({writer.failed} requests unanswered)")
    assert max(everything) <= 5.0, restart_s
    assert all(v > 0 for v in resumed.values()), resumed
    assert len(writer.acked) > 0

    down = run.deploy("down")
    assert down.returncode == 0, down.stderr
    state = run.run_file()
    assert state["state"] == "stopped"
    after = run.deploy("status", "--no-query")  # a health check: non-zero once the run is down
    assert after.returncode == 1 and "not running" in after.stdout, (after.returncode, after.stdout)
    leftovers = [p for p in pathlib.Path("/proc").iterdir() if p.name.isdigit() and _alive(int(p.name))
                 and str(run.profile).encode() in _cmdline(p)]
    assert not leftovers, [(_cmdline(p), p.name) for p in leftovers]

    db = sqlite3.connect(run.tmp / "league.sqlite")
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    stored = {r[0]: r[1] for r in db.execute(
        "SELECT result_id, episodes FROM results WHERE result_id LIKE 'fault-test:%'")}
    lost = [i for i in writer.acked if i not in stored]
    assert not lost, f"{len(lost)} acknowledged results lost"
    # aggregates were counted once per stored result (a doubled ingestion would show here)
    for source in ("training", "evaluation"):
        cells = db.execute("SELECT SUM(episodes) FROM matrix_cells WHERE run = ? AND source = ?",
                           (RUN, source)).fetchone()[0] or 0
        rows = db.execute("SELECT SUM(episodes) FROM results WHERE run = ? AND source = ?",
                          (RUN, source)).fetchone()[0] or 0
        assert cells == rows, (source, cells, rows)
    print(f"  acknowledged {len(writer.acked)}, stored {len(stored)}, lost 0, doubled 0; integrity_check ok")
    from services.league_db.store import LeagueStore

    store = LeagueStore(f"sqlite:///{run.tmp}/league.sqlite", str(run.tmp / "blobs"), read_only=True)
    try:
        checkpoints = store.list_checkpoints(RUN)
        for c in checkpoints:
            store.blobs.get(c["blob_sha256"])  # verifies the sha256 of every blob
    finally:
        store.close()
    print(f"  {len(checkpoints)} checkpoint blobs verified")


def _cmdline(p: pathlib.Path) -> bytes:
    try:
        return (p / "cmdline").read_bytes()
    except OSError:
        return b""
