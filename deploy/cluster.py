"""The Ray cluster's locked door: one token and TLS certificates from pounce's CA, and `ray
start` for a head or a joining node with both switched on.

    python -m deploy.cluster credentials runs/cluster --ip 10.0.0.1 --ip 10.0.0.2
    python -m deploy.cluster head --credentials runs/cluster --ip 10.0.0.1 --num-cpus 2
    python -m deploy.cluster join --credentials runs/cluster --address 10.0.0.1:6379 --ip 10.0.0.2

Ray's token authentication (`RAY_AUTH_MODE=token`, Ray >= 2.52) makes every control-plane RPC
and the dashboard's HTTP API ask for the token; Ray's TLS (`RAY_USE_TLS=1`) makes its gRPC
mutual TLS with certificates from the same CA as the Zenoh links (deploy/certs.py), because a
token alone would travel in clear. Every node needs both: a process without them can neither
join the cluster nor submit to it. The dashboard and its job API listen on loopback only.

The credentials folder holds `ca.pem`, `ray-node.pem` / `ray-node.key` (the node certificate:
its subjectAltName lists every node address), `ray-token` (mode 0600) and the Zenoh member pair
`pounce-member.pem` / `.key` (same CA, same addresses; the league's services get it through Ray,
deploy/ray_league.py). On Kubernetes the same files come from a Secret (deploy/manifest.py); by
hand, copy the folder to every node.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import secrets
import shutil
import subprocess
import sys

from deploy import certs

NODE_CERTIFICATE = "ray-node"
ZENOH_CERTIFICATE = "pounce-member"  # the common name the hub router's access control admits
TOKEN_FILE = "ray-token"
GCS_PORT = 6379


def make_credentials(directory: pathlib.Path, ips=(), dns=()) -> dict[str, str]:
    """The CA (made once, reused), a Ray node certificate and a Zenoh member certificate for
    `ips` / `dns`, and a token (made once: rotating it means restarting every node)."""
    paths = certs.make(directory, NODE_CERTIFICATE, ips, dns)
    zenoh = certs.make(directory, ZENOH_CERTIFICATE, ips, dns)
    token = directory / TOKEN_FILE
    if not token.is_file():
        token.write_text(secrets.token_hex(32))
        token.chmod(0o600)
    return {**paths, "zenoh_certificate": zenoh["certificate"], "zenoh_private_key": zenoh["private_key"],
            "token": str(token)}


def credential_files() -> tuple[str, ...]:
    """The files of a credentials folder every node needs (not the CA's key)."""
    return ("ca.pem", f"{NODE_CERTIFICATE}.pem", f"{NODE_CERTIFICATE}.key", TOKEN_FILE,
            f"{ZENOH_CERTIFICATE}.pem", f"{ZENOH_CERTIFICATE}.key")


def node_env(directory: pathlib.Path, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of every Ray process (node daemons, drivers, `ray job submit`) with the
    cluster's credentials: token authentication and mutual TLS. Raises FileNotFoundError when a
    credential is missing, so nothing starts without them."""
    directory = pathlib.Path(directory).resolve()
    files = {"RAY_TLS_CA_CERT": directory / "ca.pem", "RAY_TLS_SERVER_CERT": directory / f"{NODE_CERTIFICATE}.pem",
             "RAY_TLS_SERVER_KEY": directory / f"{NODE_CERTIFICATE}.key", "RAY_AUTH_TOKEN_PATH": directory / TOKEN_FILE}
    missing = [str(p) for p in files.values() if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"Ray credentials missing: {', '.join(missing)} (python -m deploy.cluster credentials)")
    env = dict(os.environ if base is None else base)
    env.pop("RAY_AUTH_TOKEN", None)  # the file is the one source: a stray variable would win over it
    env.update({k: str(v) for k, v in files.items()})
    env.update({"RAY_AUTH_MODE": "token", "RAY_USE_TLS": "1"})
    return env


def _ray() -> str:
    found = shutil.which("ray", path=os.pathsep.join([str(pathlib.Path(sys.executable).parent), os.environ.get("PATH", "")]))
    if found is None:
        raise FileNotFoundError("the `ray` command is missing: pip install '.[cluster]'")
    return found


def start_args(ip: str, num_cpus: float, resources: dict[str, float] | None = None,
               head: bool = False, address: str = "", object_store_mb: int | None = None) -> list[str]:
    """`ray start` for a head (GCS on `ip`:6379, dashboard on loopback) or a node joining
    `address`; CPUs declared logically, custom resources as given (league_db's volume)."""
    args = [_ray(), "start", f"--node-ip-address={ip}", f"--num-cpus={num_cpus}", "--disable-usage-stats"]
    if resources:
        args.append(f"--resources={json.dumps(resources)}")
    if object_store_mb:
        args.append(f"--object-store-memory={object_store_mb * 1024 * 1024}")
    if head:
        args += ["--head", f"--port={GCS_PORT}", "--dashboard-host=127.0.0.1", "--include-dashboard=true"]
    else:
        args.append(f"--address={address}")
    return args


def start(credentials: pathlib.Path, ip: str, num_cpus: float, resources=None, head: bool = False,
          address: str = "", prefix: tuple[str, ...] = (), object_store_mb: int | None = None,
          timeout_s: float = 180.0) -> subprocess.CompletedProcess:
    """Runs `ray start` (under `prefix`, e.g. `ip netns exec NS`) with the credentials; the node's
    daemons keep running after it returns."""
    return subprocess.run([*prefix, *start_args(ip, num_cpus, resources, head, address, object_store_mb)],
                          env=node_env(credentials), capture_output=True, text=True, timeout=timeout_s)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.cluster", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    cred = sub.add_parser("credentials", help="make the CA, the node certificate and the token")
    cred.add_argument("directory")
    cred.add_argument("--ip", action="append", default=[], help="a node address (every node's, for its certificate)")
    cred.add_argument("--dns", action="append", default=[])
    for name in ("head", "join"):
        p = sub.add_parser(name, help=f"ray start ({name}) with the credentials")
        p.add_argument("--credentials", required=True)
        p.add_argument("--ip", required=True, help="this node's address")
        p.add_argument("--num-cpus", type=float, default=os.cpu_count())
        p.add_argument("--resources", default="{}", help='custom resources, JSON: {"pounce_league_db": 1}')
        if name == "join":
            p.add_argument("--address", required=True, help="the head's GCS, ip:port")
    args = parser.parse_args(argv)
    if args.command == "credentials":
        for k, v in make_credentials(pathlib.Path(args.directory), args.ip, args.dns).items():
            print(f"{k:12s} {v}")
        return 0
    done = start(pathlib.Path(args.credentials), args.ip, args.num_cpus, json.loads(args.resources),
                 head=args.command == "head", address=getattr(args, "address", ""))
    sys.stdout.write(done.stdout)
    sys.stderr.write(done.stderr)
    return done.returncode


if __name__ == "__main__":
    sys.exit(main())
