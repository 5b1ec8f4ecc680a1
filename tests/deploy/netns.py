"""Network namespaces joined by a bridge: several hosts on one machine (needs root and `ip netns`)."""

import os
import signal
import subprocess
import time
import uuid


def sh(*cmd):
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {done.stderr.strip()}")
    return done.stdout


class Namespaces:
    """hub / learner / actor namespaces on a bridge in 10.<n>.<subnet>.0/24 (names unique per test)."""

    def __init__(self, subnet: int = 77):
        """`subnet`: the third octet, one per test file, so files running side by side (xdist)
        never share a /24."""
        tag = uuid.uuid4().hex[:5]
        self.bridge = f"pnb{tag}"
        self.names = {h: f"pounce-{h}-{tag}" for h in ("hub", "learner", "actor")}
        octet = int(tag, 16) % 200 + 20
        self.ips = {h: f"10.{octet}.{subnet}.{i + 2}" for i, h in enumerate(self.names)}
        self.gateway = f"10.{octet}.{subnet}.1"
        sh("ip", "link", "add", self.bridge, "type", "bridge")
        sh("ip", "addr", "add", f"{self.gateway}/24", "dev", self.bridge)
        sh("ip", "link", "set", self.bridge, "up")
        for i, (host, ns) in enumerate(self.names.items()):
            sh("ip", "netns", "add", ns)
            outside, inside = f"pv{tag}{i}", f"pi{tag}{i}"
            sh("ip", "link", "add", outside, "type", "veth", "peer", "name", inside)
            sh("ip", "link", "set", inside, "netns", ns)
            sh("ip", "link", "set", outside, "master", self.bridge)
            sh("ip", "link", "set", outside, "up")
            sh("ip", "netns", "exec", ns, "ip", "addr", "add", f"{self.ips[host]}/24", "dev", inside)
            sh("ip", "netns", "exec", ns, "ip", "link", "set", inside, "up")
            sh("ip", "netns", "exec", ns, "ip", "link", "set", "lo", "up")

    def pids(self, host: str) -> list[int]:
        """Every process in `host`'s namespace."""
        done = subprocess.run(["ip", "netns", "pids", self.names[host]], capture_output=True, text=True)
        return [int(p) for p in done.stdout.split()]

    def kill(self, host: str, sig: int = signal.SIGKILL, grace_s: float = 0.0) -> list[int]:
        """Signals every process of `host`'s namespace (SIGTERM first when `grace_s`): one node
        of a cluster, and no process of another test's nodes. (`ray stop` would find every Ray
        process of the machine, the other namespaces' included, by name.)"""
        victims = self.pids(host)
        for s in ([signal.SIGTERM] if grace_s else []) + [sig]:
            for pid in victims:
                try:
                    os.kill(pid, s)
                except ProcessLookupError:
                    pass
            if s == signal.SIGTERM:
                deadline = time.monotonic() + grace_s
                while time.monotonic() < deadline and self.pids(host):
                    time.sleep(0.2)
                victims = self.pids(host)
        return victims

    def close(self):
        for ns in self.names.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", self.bridge], capture_output=True)
