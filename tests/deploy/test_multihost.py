"""Several hosts on one machine: three network namespaces joined by a bridge, one router each.

hub (league_db as its router, the prey learner) - learner (a router, the predator learner) -
actor (a router, the actor pool), each started by `deploy/up --host` of one profile inside its
namespace, linked only by mutual-TLS router links with access control. Trajectories cross from
the actor host to the learner host and params come back; a process without credentials, or with
a certificate of the wrong name, gets nothing through.
"""

import json
import subprocess
import time

import pytest

from deploy import certs
from services.common import keys
from services.common.league_client import LeagueClient
from services.common.plumbing import query_status
from services.common.zenoh_session import ZenohConfig, open_session
from tests.deploy.netns import Namespaces
from tests.league_db.conftest import ROOT

RUN = "mh"


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("multihost")
    try:
        net = Namespaces()
    except RuntimeError as err:
        pytest.fail(f"this test needs root and ip netns (CAP_NET_ADMIN): {err}")
    member = certs.make(tmp / "certs", "pounce-member", ips=list(net.ips.values()) + [net.gateway])
    stranger = certs.make(tmp / "certs", "stranger", ips=[net.gateway])
    ep = {h: f"tls/{ip}:7447" for h, ip in net.ips.items()}
    profile = tmp / "multihost.toml"
    profile.write_text(f"""
[run]
name = "{RUN}"
[deploy]
run_dir = "{tmp}/run-{{host}}"
backoff_max_s = 2.0
[zenoh]
mode = "client"
tls_root_ca = "{member['ca']}"
tls_certificate = "{member['certificate']}"
tls_private_key = "{member['private_key']}"
acl_common_names = ["pounce-member"]
[league_db]
db_url = "sqlite:///{tmp}/league.sqlite"
blob_dir = "{tmp}/blobs"
endpoint = "{ep['hub']}"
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
matchmaking = false
[ppo]
minibatches = 4
[hosts.hub.deploy]
services = ["league_db", "learner_prey"]
[hosts.hub.zenoh]
connect = ["{ep['hub']}"]
[hosts.learner.deploy]
services = ["router", "learner_predator"]
[hosts.learner.router]
listen = ["{ep['learner']}"]
connect = ["{ep['hub']}"]
[hosts.learner.zenoh]
connect = ["{ep['learner']}"]
[hosts.actor.deploy]
services = ["router", "actor_pool"]
[hosts.actor.router]
listen = ["{ep['actor']}"]
connect = ["{ep['hub']}", "{ep['learner']}"]
[hosts.actor.zenoh]
connect = ["{ep['actor']}"]
""")
    check = subprocess.run([str(ROOT / ".venv/bin/python"), "-m", "deploy.profile", str(profile)], cwd=ROOT,
                           capture_output=True, text=True)
    assert check.returncode == 0, check.stderr
    started = []
    try:
        for host, ns in net.names.items():
            up = subprocess.run(["ip", "netns", "exec", ns, str(ROOT / "deploy/up"), "--profile", str(profile),
                                 "--host", host, "--detach"], cwd=ROOT, capture_output=True, text=True, timeout=120)
            assert up.returncode == 0, up.stderr + up.stdout
            started.append(host)
        # the test itself is a credentialed client of the hub, from outside every namespace
        session = open_session(ZenohConfig(mode="client", connect=(ep["hub"],), tls_root_ca=member["ca"],
                                           tls_certificate=member["certificate"],
                                           tls_private_key=member["private_key"]))
        yield dict(net=net, tmp=tmp, profile=profile, session=session, ep=ep, member=member, stranger=stranger)
        session.close()
    finally:
        # the hosts go down at once, as separate machines would: each waits only on its own services
        downs = [subprocess.Popen(["ip", "netns", "exec", net.names[host], str(ROOT / "deploy/down"), "--profile",
                                   str(profile), "--host", host], cwd=ROOT, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL) for host in started]
        deadline, hung = time.monotonic() + 180, []
        for host, d in zip(started, downs):
            try:
                d.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                d.kill()
                hung.append(host)
        net.close()
        # as loud as the one-by-one subprocess.run(timeout=180) it replaces
        assert not hung, f"deploy/down did not finish in 180 s on {hung}"


def logs(h):
    out = []
    for p in sorted(h["tmp"].glob("run-*/logs/*.log")):
        out.append(f"--- {p.parent.parent.name}/{p.name}\n{p.read_text(errors='replace')[-2000:]}")
    return "\n".join(out)


def test_trajectories_and_params_cross_the_hosts(hosts):
    session = hosts["session"]
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline:
        statuses = query_status(session, keys.status_any(RUN), timeout_s=2.0)
        learners = {s["role"]: s for s in statuses if s["service"] == "learner"}
        actors = [s for s in statuses if s["service"] == "actor"]
        # the predator learner (learner host) learns from the actor host's trajectories, and the
        # actor (actor host) keeps rolling out, so it has params of both learners on two hosts
        if ("predator" in learners and learners["predator"]["counters"]["updates"] >= 3 and actors
                and actors[0]["counters"]["rollouts"] >= 3):
            break
        time.sleep(1.0)
    else:
        pytest.fail(f"no traffic across the hosts\n{logs(hosts)}")
    ckpts = LeagueClient(session, RUN, timeout_s=30).checkpoints("predator")
    assert ckpts, "the learner host registered no checkpoint at the hub"
    for host in ("hub", "learner", "actor"):
        state = json.loads((hosts["tmp"] / f"run-{host}" / "run.json").read_text())
        assert state["state"] == "up" and all(s["restarts"] == 0 for s in state["services"].values()), state


def _delivered(hosts, sender_cfg, key):
    """Did a put from a session with `sender_cfg` reach a credentialed subscriber on `key`?"""
    got = []
    sub = hosts["session"].declare_subscriber(
        key, lambda s: got.append(1) if s.payload.to_bytes() == b"intruder" else None)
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


def test_a_process_without_the_credentials_cannot_publish(hosts):
    ep, member, stranger = hosts["ep"], hosts["member"], hosts["stranger"]
    key = keys.traj(RUN, "predator", "intruder")
    creds = dict(tls_root_ca=member["ca"], tls_certificate=member["certificate"], tls_private_key=member["private_key"])
    # the control: a member's put arrives, so the checks below can fail
    assert _delivered(hosts, ZenohConfig(mode="client", connect=(ep["actor"],), **creds), key)
    # no certificate at all, as a peer (which opens its session without error) and as a client
    assert not _delivered(hosts, ZenohConfig(mode="peer", connect=(ep["actor"],), listen=("tcp/127.0.0.1:0",)), key)
    assert not _delivered(hosts, ZenohConfig(mode="client", connect=(ep["actor"].replace("tls/", "tcp/"),)), key)
    # a certificate from the same CA but not a member's name: refused by the routers' access control
    wrong_name = dict(tls_root_ca=stranger["ca"], tls_certificate=stranger["certificate"],
                      tls_private_key=stranger["private_key"])
    assert not _delivered(hosts, ZenohConfig(mode="client", connect=(ep["actor"],), **wrong_name), key)
    assert not _delivered(hosts, ZenohConfig(mode="client", connect=(ep["actor"],), **wrong_name),
                          keys.params(RUN, "predator"))
