"""The one place a Zenoh session is configured (loopback by default, multicast scouting off).

The league_db process is the router (`mode = "router"`, listening on the hub endpoint). On one
machine every other process is a peer that connects to it; on a Ray cluster every other process
is a TLS client of it (deploy/ray_league.py tells them where it is).

Credentials: with `tls_root_ca`, `tls_certificate` and `tls_private_key` set, links are mutual
TLS (`tls/host:port` endpoints): a process without a certificate from that CA cannot connect (a
peer still *opens* its session, but nothing it publishes arrives). With `acl_common_names`, the
router also enforces Zenoh access control: only certificates with one of those common names may
publish, subscribe or query under `pounce/**`.
"""

from __future__ import annotations

import dataclasses
import json

import zenoh

# ZenohConfig lives in config.py (Zenoh-free, so the supervisor reads it too); services import it from here.
from services.common.config import HUB_ENDPOINT, ZenohConfig

_ACL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def build_config(cfg: ZenohConfig) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    # Peers listen on a free loopback port (never 0.0.0.0); the router on its hub endpoint;
    # clients do not listen.
    if cfg.mode != "client":
        default = "tls/127.0.0.1:0" if cfg.tls else "tcp/127.0.0.1:0"  # never a plain listener beside TLS
        conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen) or [default]))
    if cfg.tls:
        conf.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": cfg.tls_root_ca, "enable_mtls": True,
            "listen_certificate": cfg.tls_certificate, "listen_private_key": cfg.tls_private_key,
            "connect_certificate": cfg.tls_certificate, "connect_private_key": cfg.tls_private_key,
        }))
    if cfg.acl_common_names and cfg.mode == "router":
        conf.insert_json5("access_control", json.dumps({
            "enabled": True, "default_permission": "deny",
            "rules": [{"id": "pounce", "messages": _ACL_MESSAGES, "flows": ["egress", "ingress"],
                       # `**` never matches a verbatim chunk like `@v1`: name it
                       "permission": "allow", "key_exprs": ["pounce/**", "pounce/@v1/**"]}],
            "subjects": [{"id": "members", "cert_common_names": list(cfg.acl_common_names)}],
            "policies": [{"rules": ["pounce"], "subjects": ["members"]}],
        }))
    conf.insert_json5("scouting/multicast/enabled", "false")
    # Gossip through the router is how peers learn of each other (multicast is off); without it
    # peers connected to the same router exchange nothing (seen with eclipse-zenoh 1.10.2).
    conf.insert_json5("scouting/gossip/enabled", "true")
    return conf


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    return zenoh.open(build_config(cfg))


def open_hub_client(cfg: ZenohConfig, hub_endpoint: str = HUB_ENDPOINT) -> zenoh.Session:
    """A client session of this host's router (the hub on one machine) with the profile's
    credentials: what a command that asks the running services (league standings, deploy
    status) opens. Raises zenoh.ZError when nothing listens there."""
    connect = cfg.connect if cfg.mode == "client" else (hub_endpoint,)
    return open_session(cfg.as_client(connect))


@dataclasses.dataclass(frozen=True)
class ZenohFile:
    """Just [zenoh] of a profile (tools that only talk: deploy/status)."""

    zenoh: ZenohConfig = ZenohConfig()

