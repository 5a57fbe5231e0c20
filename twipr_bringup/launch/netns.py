"""Two emulated hosts for the graph: network namespaces joined by a veth pair (REFERENCE §3b).

Used by the multi-host test and the bench. `two_hosts()` builds two namespaces, each with
its own end of one veth pair and an address private to that pair, and deletes them (and
with them the pair) on exit, even after an error. `Host.argv(cmd)` runs a command inside
a namespace with a /dev/shm of its own (a `GraphSession(..., prefix=host.argv())` runs
bringup there). Needs root and iproute2.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

from twipr_msgs_py.dds import apply_loopback_profile
from twipr_msgs_py.errors import TwiprError

__all__ = ["Host", "NetnsError", "cannot_build", "two_hosts"]


class NetnsError(TwiprError, RuntimeError):
    """The namespaces could not be built (not root, no iproute2, ...)."""


@dataclass(frozen=True)
class Host:
    """One emulated host: a network namespace, its veth end, its address, the other's."""

    name: str
    veth: str
    address: str
    peer: str

    def argv(self, *cmd: str) -> list[str]:
        """`cmd` inside this namespace, with a private /dev/shm (REFERENCE §3b)."""
        return ["ip", "netns", "exec", self.name, "unshare", "--mount", "--propagation",
                "private", "sh", "-c", 'mount -t tmpfs tmpfs /dev/shm && exec "$@"', "sh",
                *cmd]

    def env(self, base: Mapping[str, str]) -> dict[str, str]:
        """`base` with the discovery variables of a tool started by hand on this host."""
        env = dict(base, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", ROS_STATIC_PEERS=self.peer,
                   FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
        apply_loopback_profile(env)  # takes the loopback profile away: the veth is used
        return env


def cannot_build() -> str | None:
    """Why namespaces cannot be built here (None: they can)."""
    if os.geteuid() != 0:
        return "needs root for ip netns"
    for tool in ("ip", "unshare", "mount"):
        if shutil.which(tool) is None:
            return f"needs {tool}"
    return None


@contextlib.contextmanager
def two_hosts(tag: str | None = None) -> Iterator[tuple[Host, Host]]:
    """Two hosts A and B on one veth pair with the addresses 10.213.N.1 and .2 (/30).

    Raises
    ------
    NetnsError : if they cannot be built.
    """
    reason = cannot_build()
    if reason:
        raise NetnsError(reason)
    tag = tag or f"{os.getpid() % 100000}"
    octet = int(tag) % 250 + 1 if tag.isdigit() else 1
    a = Host(f"twipr_a{tag}", f"vta{tag}", f"10.213.{octet}.1", f"10.213.{octet}.2")
    b = Host(f"twipr_b{tag}", f"vtb{tag}", f"10.213.{octet}.2", f"10.213.{octet}.1")

    def ip(*args: str) -> None:
        r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
        if r.returncode != 0:
            raise NetnsError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    try:
        for h in (a, b):
            ip("netns", "add", h.name)
        ip("link", "add", a.veth, "type", "veth", "peer", "name", b.veth)
        for h in (a, b):
            ip("link", "set", h.veth, "netns", h.name)
            ip("-n", h.name, "addr", "add", f"{h.address}/30", "dev", h.veth)
            ip("-n", h.name, "link", "set", "lo", "up")
            ip("-n", h.name, "link", "set", h.veth, "up")
        yield a, b
    finally:
        for h in (a, b):  # deleting a namespace deletes its end of the veth, and the pair
            subprocess.run(["ip", "netns", "del", h.name], capture_output=True, timeout=20)
