"""The league on a real Ray cluster (deploy/ray_league.py): three Ray nodes on this machine, each
in its own network namespace, started with the cluster's credentials (deploy/cluster.py).

`deploy/up --profile P` (engine ray) starts the local-size league as Ray actors and returns; both
roles register checkpoints and the evaluator writes results. The actor pool grows and shrinks
with `deploy/scale` while nothing else restarts. Then every process of one worker node gets
kill -9: its services come back on the other nodes, a learner resumes from its checkpoint, and no
acknowledged result is lost or counted twice. `deploy/down` ends it. A Zenoh client without the
member certificate gets nothing from the hub, and no service listens in plaintext off loopback.
"""

import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from deploy import certs, cluster
from services.common import keys
from services.common.league_client import LeagueClient, LeagueError, LeagueUnavailable
from services.common.plumbing import query_status
from services.common.zenoh_session import ZenohConfig, open_session
from tests.deploy.netns import Namespaces
from tests.deploy.test_deploy import ResultWriter, tiny_league, wait_for
from tests.league_db.conftest import ROOT

RUN = "rl"
NODE_CPUS = 4  # logical: each node could hold the whole league, so a lost node's actors fit elsewhere
# Ray's own health checks (a dead node is noticed in ~15 s): faster ones declared a busy head dead
# on 2 cores.


def in_ns(ns, *cmd, timeout=600):
    return subprocess.run(["ip", "netns", "exec", ns, *cmd], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


class Cluster:
    def __init__(self, tmp):
        self.tmp = tmp
        self.net = Namespaces(subnet=79)
        self.creds = tmp / "creds"
        ips = list(self.net.ips.values())
        cluster.make_credentials(self.creds, ips=ips + [self.net.gateway])
        self.stranger = certs.make(tmp / "creds", "stranger", ips=[self.net.gateway])
        self.head = f"{self.net.ips['hub']}:{cluster.GCS_PORT}"
        self.hub = f"tls/{self.net.ips['hub']}:7447"
        self.started = []
        self.profile = tmp / "cluster.toml"
        self.profile.write_text(f"""
[run]
name = "{RUN}"
[deploy]
engine = "ray"
services = ["league_db", "learner_predator", "learner_prey", "actor_pool", "evaluator"]
run_dir = "{tmp}/run"
stable_after_s = 5.0
backoff_max_s = 1.0
status_every_s = 3.0
stop_timeout_s = 20.0
[ray]
address = "{self.head}"
credentials = "{self.creds}"
[league_db]
db_url = "sqlite:///{tmp}/league.sqlite"
blob_dir = "{tmp}/blobs"
""" + tiny_league(tmp))

    def start_nodes(self):
        for host in ("hub", "learner", "actor"):
            head = host == "hub"
            done = cluster.start(self.creds, self.net.ips[host], NODE_CPUS, {"pounce_league_db": 1} if head else None,
                                 head=head, address="" if head else self.head,
                                 prefix=("ip", "netns", "exec", self.net.names[host]), object_store_mb=100)
            self.started.append(host)
            assert done.returncode == 0, done.stderr[-3000:] + done.stdout[-2000:]

    def deploy(self, command, *args, timeout=600):
        """A deploy command, run as a driver on the head's node."""
        return in_ns(self.net.names["hub"], sys.executable, "-m", "deploy.supervisor", command,
                     "--profile", str(self.profile), *args, timeout=timeout)

    def status(self, must=True):
        """deploy/status --json -> (its JSON, exit code); (None, code) when it printed nothing
        and `must` is off (a driver may fail to connect while the cluster loses a node)."""
        done = self.deploy("status", "--json", "--no-query", timeout=120)
        if not done.stdout.strip():
            assert not must, done.stderr[-2000:]
            return None, done.returncode
        return json.loads(done.stdout), done.returncode  # Ray's own messages go to stderr

    def logs(self):
        return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-2000:]}"
                         for p in sorted((self.tmp / "run" / "logs").glob("*.log")))

    def member(self):
        return ZenohConfig(mode="client", connect=(self.hub,), tls_root_ca=str(self.creds / "ca.pem"),
                           tls_certificate=str(self.creds / "pounce-member.pem"),
                           tls_private_key=str(self.creds / "pounce-member.key"))

    def close(self):
        for host in self.started:
            self.net.kill(host, grace_s=10.0)  # this test's nodes only (not `ray stop`: see netns.kill)
        self.net.close()


@pytest.fixture(scope="module")
def league(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ray_league")
    try:
        c = Cluster(tmp)
    except RuntimeError as err:
        pytest.fail(f"this test needs root and ip netns (CAP_NET_ADMIN): {err}")
    try:
        c.start_nodes()
        t0 = time.monotonic()
        up = c.deploy("up")
        assert up.returncode == 0, up.stderr[-3000:] + up.stdout[-2000:] + c.logs()
        c.up_s = time.monotonic() - t0
        c.session = open_session(c.member())
        c.league = LeagueClient(c.session, RUN, timeout_s=10)

        def both_roles():
            roles = {ck["role"] for ck in c.league.checkpoints()}
            return roles >= {"predator", "prey"}
        wait_for(both_roles, 600, "both roles' first checkpoints", c, poll_s=1.0)
        c.first_checkpoints_s = time.monotonic() - t0
        yield c
        c.session.close()
    finally:
        try:
            c.deploy("down", timeout=300)
        finally:
            c.close()


def _pounce_processes():
    """pid -> command line of every `pounce service` process of this test's run."""
    out = {}
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                cmd = open(f"/proc/{p}/cmdline", "rb").read().split(b"\0")
            except OSError:
                continue
            if b"services.cli" in cmd and any(f"pounce-{RUN}-".encode() in a for a in cmd):
                out[int(p)] = [a.decode(errors="replace") for a in cmd if a]
    return out


def test_the_league_comes_up_on_the_cluster_and_plays(league):
    c = league
    print(f"\nray league: deploy/up returned in {c.up_s:.1f} s; both roles' first checkpoints "
          f"{c.first_checkpoints_s:.1f} s after it started")
    assert c.first_checkpoints_s <= 600
    state, code = c.status()
    assert code == 0 and state["healthy"], state
    placed = {s["name"]: s["node"] for s in state["services"]}
    assert set(placed) == {"league_db", "learner_predator", "learner_prey", "evaluator", "actor_worker_0"}
    assert placed["league_db"] == c.net.ips["hub"]  # pinned to the database volume's node
    assert len(set(placed.values())) >= 2, placed  # spread over the nodes
    print(f"  placement: {placed}")
    # The evaluator writes results through the hub.
    wait_for(lambda: c.league.matrix(source="evaluation").get("cells"), 600, "the evaluator's first results", c,
             poll_s=1.0)

    # No service listens in plaintext off loopback; the hub listens on TLS only.
    pids = set(_pounce_processes())
    assert len(pids) == 5, _pounce_processes()
    for host, ns in c.net.names.items():
        for line in in_ns(ns, "ss", "-ltnpH").stdout.splitlines():
            if {int(p) for p in re.findall(r"pid=(\d+)", line)} & pids:
                addr = line.split()[3]
                assert addr.startswith("127.0.0.1:") or addr == c.hub.split("/")[1], (host, line)


def _delivered(c, sender_cfg, key):
    """Did a put from a session with `sender_cfg` reach a credentialed subscriber on `key`?"""
    got = []
    sub = c.session.declare_subscriber(key, lambda s: got.append(1) if s.payload.to_bytes() == b"intruder" else None)
    try:
        try:
            sender = open_session(sender_cfg)
        except Exception:
            return False  # could not even connect
        try:
            time.sleep(1.0)
            for _ in range(5):
                sender.put(key, b"intruder")
                time.sleep(0.2)
            time.sleep(1.0)
        finally:
            sender.close()
        return bool(got)
    finally:
        sub.undeclare()


def test_a_process_without_the_member_certificate_gets_nothing_from_the_hub(league):
    """Refusal tested by delivery and by queries: with mutual TLS a peer without a certificate
    still opens its session, so only what arrives tells."""
    c = league
    key = keys.traj(RUN, "predator", "intruder")
    assert _delivered(c, c.member(), key)  # the control: a member's put arrives
    plain = c.hub.replace("tls/", "tcp/")
    assert not _delivered(c, ZenohConfig(mode="peer", connect=(c.hub,), listen=("tcp/127.0.0.1:0",)), key)
    assert not _delivered(c, ZenohConfig(mode="client", connect=(plain,)), key)
    stranger = ZenohConfig(mode="client", connect=(c.hub,), tls_root_ca=str(c.creds / "ca.pem"),
                           tls_certificate=c.stranger["certificate"], tls_private_key=c.stranger["private_key"])
    assert not _delivered(c, stranger, key)
    assert not _delivered(c, stranger, keys.params(RUN, "predator"))
    session = open_session(stranger)  # same CA, another name: the hub's access control refuses it
    try:
        with pytest.raises(LeagueUnavailable):
            LeagueClient(session, RUN, timeout_s=3).checkpoints()
        assert query_status(session, keys.status_any(RUN), timeout_s=2.0) == []
    finally:
        session.close()


def test_status_shows_live_counters_and_attach_follows_until_ctrl_c(league):
    c = league

    def live_counters():  # run alone, this test can meet a league whose learners have not published yet
        done = c.deploy("status", timeout=120)
        assert done.returncode == 0, done.stdout + done.stderr[-2000:]
        rows = {line.split()[0]: line for line in done.stdout.splitlines()[2:]}
        return "version" in rows.get("learner_predator", "") and "rollouts" in rows.get("actor_worker_0", "")
    wait_for(live_counters, 300, "the learners' and the actor's counters in deploy/status", c, poll_s=2.0)
    attached = subprocess.Popen(["ip", "netns", "exec", c.net.names["hub"], sys.executable, "-m", "deploy.supervisor",
                                 "up", "--profile", str(c.profile), "--attach"], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)
    lines = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not any("league_db:running@" in line for line in lines):
            lines.append(attached.stdout.readline())
        attached.send_signal(signal.SIGINT)
        out, _ = attached.communicate(timeout=60)
    finally:
        attached.kill()
    assert attached.returncode == 0 and "detached" in out, lines + [out]
    assert any("learner_prey:running@" in line for line in lines), lines
    assert c.status()[1] == 0  # detaching leaves the league running


def test_the_actor_pool_grows_and_shrinks_and_nothing_else_restarts(league):
    c = league
    before = {s["name"]: s["pid"] for s in c.status()[0]["services"]}
    grown = c.deploy("scale", "--workers", "2", timeout=300)
    assert grown.returncode == 0, grown.stderr[-2000:] + grown.stdout

    def two_actors():
        return len([s for s in query_status(c.session, keys.status_any(RUN), timeout_s=2.0)
                    if s["service"] == "actor"]) == 2
    wait_for(two_actors, 300, "the second worker's status", c, poll_s=1.0)
    state = c.status()[0]
    assert {s["name"] for s in state["services"]} == set(before) | {"actor_worker_1"}
    assert all(s["pid"] == before[s["name"]] for s in state["services"] if s["name"] in before)
    shrunk = c.deploy("scale", "--workers", "1", timeout=300)
    assert shrunk.returncode == 0, shrunk.stderr[-2000:]
    state = c.status()[0]
    assert {s["name"]: s["pid"] for s in state["services"]} == before


def _serving(c, services):
    """Every service answers: league_db its queries, the others their status queryables."""
    try:
        c.league.checkpoints()
    except (LeagueError, LeagueUnavailable):
        return False
    statuses = query_status(c.session, keys.status_any(RUN), timeout_s=1.0)
    kinds = {("learner", s.get("role")) if s["service"] == "learner" else (s["service"], None) for s in statuses}
    return all(kind in kinds for kind in services)


def test_a_lost_node_s_services_come_back_elsewhere_and_nothing_is_lost(league):
    c = league
    state = c.status()[0]
    on = {}
    for s in state["services"]:
        on.setdefault(s["node"], []).append(s["name"])
    workers = [h for h in ("learner", "actor") if c.net.ips[h] in on]
    # The worker node with a learner on it if there is one, else the busiest.
    victim = max(workers, key=lambda h: (any(n.startswith("learner_") for n in on[c.net.ips[h]]), len(on[c.net.ips[h]])))
    lost = on[c.net.ips[victim]]
    moved_learners = [n for n in lost if n.startswith("learner_")]
    ckpts = c.league.checkpoints()
    writer = ResultWriter(c, next(k["id"] for k in ckpts if k["role"] == "predator"),
                          next(k["id"] for k in ckpts if k["role"] == "prey"), run_name=RUN)
    writer.start()
    try:
        time.sleep(2.0)
        assert c.net.pids(victim)
        t0 = time.monotonic()
        c.net.kill(victim)
        c.started.remove(victim)
        expected = [("learner", "predator"), ("learner", "prey"), ("actor", None), ("evaluator", None)]

        # Serving again is timed by the services' own answers over Zenoh (a query costs ~1 s);
        # where Ray placed them is read after, from deploy/status: a status subprocess takes
        # several seconds on a loaded machine, which would count into the time as poll latency.
        wait_for(lambda: _serving(c, expected), 600, f"the services of the {victim} node ({lost}) serving", c,
                 poll_s=0.5)
        back_s = time.monotonic() - t0

        def placed_elsewhere():
            state, code = c.status(must=False)
            if state is None:
                return None
            return code == 0 and c.net.ips[victim] not in {s["node"] for s in state["services"]} and state
        state = wait_for(placed_elsewhere, 600, f"the services of the {victim} node ({lost}) elsewhere", c,
                         poll_s=1.0)
        confirmed_s = time.monotonic() - t0
        time.sleep(2.0)
    finally:
        writer.stop.set()
        writer.join(timeout=60)
    resumed = {}
    for name in moved_learners:
        role = name.split("_")[1]
        resumed[name] = next(s["counters"]["resumed_from_update"]
                             for s in query_status(c.session, keys.status_any(RUN), timeout_s=2.0)
                             if s["service"] == "learner" and s["role"] == role)
    placed = {s["name"]: (s["node"], s.get("restarts")) for s in state["services"]}
    print(f"\nray league: kill -9 of every process of the {victim} node ({', '.join(lost)}): every service "
          f"serving again after {back_s:.1f} s (deploy/status healthy at {confirmed_s:.1f} s; the cold start "
          f"took {c.first_checkpoints_s:.1f} s); now {placed}; "
          f"moved learners resumed from update {resumed}; "
          f"{len(writer.acked)} results acknowledged during it ({writer.failed} unanswered)")
    assert all(v > 0 for v in resumed.values()), resumed
    assert all(placed[n][1] and placed[n][1] >= 1 for n in lost), placed
    # Issue 27's target is 60 s, measured alone (18.5-32.5 s, benchmarks/RESULTS.md). Here the test
    # may run beside a worker compiling XLA on both of CI's cores: it took 60.05, 63.9 and 122.3 s
    # there with nothing wrong. So the yardstick is this machine's own cold start, measured by the
    # fixture under the same kind of load (46.7-68.5 s alone): a recovery may take Ray's detection
    # of the dead node plus twice a cold start, and no less than twice the target. One that stalls
    # (a restart loop, a placement that waits for the lost node) fails.
    limit_s = max(120.0, 30.0 + 2.0 * c.first_checkpoints_s)
    assert back_s <= limit_s, (back_s, limit_s, c.first_checkpoints_s)

    down = c.deploy("down", timeout=300)
    assert down.returncode == 0, down.stderr[-2000:]
    state, code = c.status()
    assert code == 1 and not state["services"], state
    assert not _pounce_processes(), _pounce_processes()
    db = sqlite3.connect(c.tmp / "league.sqlite")
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    stored = {r[0] for r in db.execute("SELECT result_id FROM results WHERE result_id LIKE 'fault-test:%'")}
    missing = [i for i in writer.acked if i not in stored]
    assert writer.acked and not missing, f"{len(missing)} acknowledged results lost"
    for source in ("training", "evaluation"):
        cells = db.execute("SELECT SUM(episodes) FROM matrix_cells WHERE run = ? AND source = ?",
                           (RUN, source)).fetchone()[0] or 0
        rows = db.execute("SELECT SUM(episodes) FROM results WHERE run = ? AND source = ?",
                          (RUN, source)).fetchone()[0] or 0
        assert cells == rows, (source, cells, rows)


def test_each_service_gets_the_cluster_s_bus_and_the_hub_it_was_told():
    """The node-local profile: the user's sections, the bus replaced by a TLS client of the hub
    with the node's member pair, [ray] left out; one actor per worker, the hub first."""
    import pathlib

    from deploy.profile import load_deploy, read_profile, resolve
    from deploy.ray_league import actor_names, kind_of, service_profile

    mapping = read_profile(resolve("cluster"))
    out = service_profile(mapping, "tls/10.1.2.3:7447", pathlib.Path("/node/creds"))
    assert out["zenoh"]["connect"] == ["tls/10.1.2.3:7447"] and out["zenoh"]["mode"] == "client"
    assert out["zenoh"]["tls_private_key"] == "/node/creds/pounce-member.key"
    assert out["zenoh"]["acl_common_names"] == ["pounce-member"]
    assert out["league_db"]["endpoint"] == "tls/10.1.2.3:7447" and out["league_db"]["db_url"] == mapping["league_db"]["db_url"]
    assert "ray" not in out and out["learner"] == mapping["learner"]
    sections = load_deploy(mapping)
    assert actor_names(sections) == ["league_db", "learner_predator", "learner_prey", "evaluator",
                                     "actor_worker_0", "actor_worker_1"]
    assert actor_names(sections, workers=0)[-1] == "evaluator"
    assert kind_of("actor_worker_7") == "actor_pool" and kind_of("learner_prey") == "learner_prey"
