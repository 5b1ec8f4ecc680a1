"""The Ray cluster's locked door (deploy/cluster.py), on a real three-node cluster on this
machine: a head and a member node, each in its own network namespace, both started with the
token and TLS credentials, and an intruder namespace without them. The member joins; the
intruder can neither join, nor connect a driver, nor submit a job; the dashboard and job API
listen on loopback only."""

import json
import os
import subprocess
import sys
import time

import pytest

from deploy import cluster
from tests.deploy.netns import Namespaces


def in_ns(ns: str, *cmd, env=None, timeout=120):
    return subprocess.run(["ip", "netns", "exec", ns, *cmd], env=env, capture_output=True, text=True, timeout=timeout)


def refused(ns: str, *cmd, env, marker: str = "NODES", timeout=15) -> bool:
    """True when the command got nothing: it failed, or it was still retrying a connection the
    cluster never accepted after `timeout` s, without ever printing `marker`."""
    try:
        done = in_ns(ns, *cmd, env=env, timeout=timeout)
    except subprocess.TimeoutExpired as err:
        return marker not in (err.stdout or b"").decode(errors="replace")
    return done.returncode != 0 and marker not in done.stdout


@pytest.fixture(scope="module")
def door(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cluster")
    try:
        net = Namespaces(subnet=78)
    except RuntimeError as err:
        pytest.fail(f"this test needs root and ip netns (CAP_NET_ADMIN): {err}")
    creds = tmp / "creds"
    cluster.make_credentials(creds, ips=list(net.ips.values()))
    hub, member, intruder = (net.names[h] for h in ("hub", "learner", "actor"))
    # The namespaces share the file system, so the nodes share Ray's session folder, as the
    # nodes of Ray's own one-machine test clusters do.
    try:
        for ns, ip, extra in ((hub, net.ips["hub"], {"head": True}),
                              (member, net.ips["learner"], {"address": f"{net.ips['hub']}:{cluster.GCS_PORT}"})):
            done = cluster.start(creds, ip, 1, {"pounce_league_db": 1} if extra.get("head") else None,
                                 prefix=("ip", "netns", "exec", ns), object_store_mb=100, **extra)
            assert done.returncode == 0, done.stderr[-3000:] + done.stdout[-2000:]
        yield {"net": net, "creds": creds, "tmp": tmp, "hub": hub, "member": member, "intruder": intruder}
    finally:
        for host in net.names:
            net.kill(host, grace_s=10.0)  # this test's nodes only (another test's cluster may run beside)
        net.close()


DRIVER = r'''
import json, sys, ray
ray.init(address=sys.argv[1], log_to_driver=False)
nodes = [n for n in ray.nodes() if n["Alive"]]
print("NODES " + json.dumps(sorted(n["NodeManagerAddress"] for n in nodes)))
'''


def test_a_node_with_the_credentials_joins_and_an_intruder_gets_nothing(door):
    net, creds = door["net"], door["creds"]
    head = f"{net.ips['hub']}:{cluster.GCS_PORT}"
    # The member's driver, with the credentials, sees both nodes.
    deadline = time.monotonic() + 60
    while True:
        done = in_ns(door["member"], sys.executable, "-c", DRIVER, head, env=cluster.node_env(creds))
        seen = [json.loads(line[6:]) for line in done.stdout.splitlines() if line.startswith("NODES ")]
        if seen and len(seen[0]) == 2 or time.monotonic() > deadline:
            break
        time.sleep(2)
    assert seen == [sorted([net.ips["hub"], net.ips["learner"]])], done.stderr[-3000:]

    bare = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    intruder = door["intruder"]
    # No credentials at all: no join, no driver.
    assert refused(intruder, *cluster.start_args(net.ips["actor"], 1, address=head), env=bare, marker="Ray runtime started")
    assert refused(intruder, sys.executable, "-c", DRIVER, head, env=bare)
    # TLS certificates from the CA but a wrong token: the control plane still refuses.
    stranger_token = door["tmp"] / "stranger-token"
    stranger_token.write_text("0" * 64)
    wrong_token = {**cluster.node_env(creds, bare), "RAY_AUTH_TOKEN_PATH": str(stranger_token)}
    assert refused(intruder, sys.executable, "-c", DRIVER, head, env=wrong_token)
    assert refused(intruder, *cluster.start_args(net.ips["actor"], 1, address=head), env=wrong_token,
                   marker="Ray runtime started")
    # The token but no TLS (a plaintext client): refused at the handshake.
    token_only = {**bare, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(creds / cluster.TOKEN_FILE)}
    assert refused(intruder, sys.executable, "-c", DRIVER, head, env=token_only)
    # The control: from the intruder's own namespace, with the credentials, a driver gets in, so
    # the refusals above were the door's and not the network's.
    assert not refused(intruder, sys.executable, "-c", DRIVER, head, env=cluster.node_env(creds, bare), timeout=90)
    # The cluster still has exactly its two nodes.
    done = in_ns(door["member"], sys.executable, "-c", DRIVER, head, env=cluster.node_env(creds))
    assert [json.loads(line[6:]) for line in done.stdout.splitlines() if line.startswith("NODES ")] == \
        [sorted([net.ips["hub"], net.ips["learner"]])]


def test_the_dashboard_and_job_api_listen_on_loopback_only(door):
    """Its job API cannot be reached from another node, and on the head's loopback it wants
    the token."""
    listening = in_ns(door["hub"], "ss", "-ltnH").stdout
    dashboard = [line.split()[3] for line in listening.splitlines() if line.split()[3].endswith(":8265")]
    assert dashboard and all(addr.startswith("127.0.0.1:") for addr in dashboard), listening
    bare = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    assert refused(door["intruder"], cluster._ray(), "job", "submit", f"--address=http://{door['net'].ips['hub']}:8265",
                   "--", "echo", "pwned", env=bare, marker="pwned")
    local = in_ns(door["hub"], "curl", "-s", "-o", "/dev/null", "-w", "%{http_code}",
                  "http://127.0.0.1:8265/api/jobs/", env=bare, timeout=30)
    assert local.stdout.strip() in ("401", "403"), local.stdout
