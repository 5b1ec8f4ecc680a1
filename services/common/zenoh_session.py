"""The one place a Zenoh session is configured (loopback by default, multicast scouting off).

On one machine the league_db process is the router (`mode = "router"`, listening on the hub
endpoint) and every other process is a peer that connects to it. On several hosts each host runs
a router and routers connect to each other (the multihost profile fills `connect`).
"""

from __future__ import annotations

import dataclasses
import json

import zenoh

HUB_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclasses.dataclass(frozen=True)
class ZenohConfig:
    mode: str = "peer"
    """peer | router | client."""
    connect: tuple[str, ...] = (HUB_ENDPOINT,)
    """Endpoints dialled at start (the hub router on one machine)."""
    listen: tuple[str, ...] = ()
    """Endpoints this session listens on (the router: the hub endpoint)."""

    def __post_init__(self):
        if self.mode not in ("peer", "router", "client"):
            raise ValueError(f"zenoh.mode must be peer, router or client, got {self.mode!r}")


def router_config(endpoint: str = HUB_ENDPOINT) -> ZenohConfig:
    return ZenohConfig(mode="router", connect=(), listen=(endpoint,))


def build_config(cfg: ZenohConfig) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    # Peers listen on a free loopback port (never 0.0.0.0); the router on its hub endpoint;
    # clients do not listen.
    if cfg.mode != "client":
        conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen) or ["tcp/127.0.0.1:0"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    # Gossip through the router is how peers learn of each other (multicast is off); without it
    # peers connected to the same router exchange nothing (seen with eclipse-zenoh 1.10.2).
    conf.insert_json5("scouting/gossip/enabled", "true")
    return conf


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    return zenoh.open(build_config(cfg))
