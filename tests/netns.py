"""Network namespaces joined by veth links, for tests across hosts. Not a test module.

``hosts(hub=None)`` makes namespaces ``b`` and ``c``, each linked by a veth pair to the
hub: a namespace ``a`` of its own, or (``hub`` "root") this host's own namespace, where
launch.py runs as in any other test. The hub is 10.77.1.1 to b (b is 10.77.1.2) and
10.77.2.1 to c. ``link(hosts, "c", up)`` takes a link down or up (a cable pulled). Root
only: ``netns_available()`` says why not elsewhere.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from contextlib import contextmanager

NETS = {"b": "10.77.1", "c": "10.77.2"}


def ip(*args) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


def netns_available() -> str | None:
    """None if network namespaces can be made here, else why not."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no 'ip' command (iproute2)"
    probe = f"dmpcprobe{os.getpid()}"
    try:
        ip("netns", "add", probe)
        ip("netns", "del", probe)
    except (subprocess.SubprocessError, OSError) as exc:
        return f"cannot create a network namespace: {exc}"
    return None


@contextmanager
def hosts(hub: str | None = None):
    """{"ns": {"a"?, "b", "c"}, "links": {h: (hub end, h end)}, "hub": {h: hub address}};
    everything made is removed on the way out."""
    tag = f"{os.getpid() % 10000}{id(object()) % 100}"
    ns = {h: f"dmpc{tag}{h}" for h in ("bc" if hub == "root" else "abc")}
    links = {h: (f"d{tag}a{h}", f"d{tag}{h}a") for h in NETS}
    made_links = []
    try:
        for n in ns.values():
            ip("netns", "add", n)
            ip("-n", n, "link", "set", "lo", "up")
        for h, (hub_end, h_end) in links.items():
            net = NETS[h]
            ip("link", "add", hub_end, "type", "veth", "peer", "name", h_end)
            made_links.append(hub_end)
            ip("link", "set", h_end, "netns", ns[h])
            hub_cmd = ("-n", ns["a"]) if hub != "root" else ()
            if hub != "root":
                ip("link", "set", hub_end, "netns", ns["a"])
            ip(*hub_cmd, "addr", "add", f"{net}.1/24", "dev", hub_end)
            ip("-n", ns[h], "addr", "add", f"{net}.2/24", "dev", h_end)
            ip(*hub_cmd, "link", "set", hub_end, "up")
            ip("-n", ns[h], "link", "set", h_end, "up")
        yield {"ns": ns, "links": links, "hub": {h: f"{NETS[h]}.1" for h in NETS}, "root": hub}
    finally:
        for n in ns.values():
            subprocess.run(["ip", "netns", "del", n], capture_output=True, timeout=10)
        for link in made_links:  # a veth end left in this namespace (the root hub)
            subprocess.run(["ip", "link", "del", link], capture_output=True, timeout=10)


def link(h: dict, host: str, up: bool) -> None:
    """Take the link between the hub and ``host`` down or up (from ``host``'s end)."""
    ip("-n", h["ns"][host], "link", "set", h["links"][host][1], "up" if up else "down")


def in_ns(h: dict, host: str, cmd: list) -> list:
    """``cmd`` run inside ``host``'s namespace."""
    return ["ip", "netns", "exec", h["ns"][host], *cmd]
