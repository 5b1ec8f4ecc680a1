"""Network namespaces joined by a bridge: several hosts on one machine (needs root and `ip netns`)."""

import subprocess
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

    def close(self):
        for ns in self.names.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", self.bridge], capture_output=True)
