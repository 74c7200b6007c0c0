#!/usr/bin/env python3
"""A throw-away multi-host network made of Linux network namespaces (needs root and iproute2).

    h0 (router host)   r1   r2   r3 (robot hosts)        one namespace each, "eth0" in each,
        |              |    |    |                       10.213.0.1, .2, .3, ... /24 on those links only
        +--------------+----+----+---- br0 in its own namespace (the switch)

Every namespace is named ``misc-<host>-<pid>-<n>`` (``misc-br-<pid>-<n>`` for the switch), so runs never
collide and namespaces left by a crashed run (its pid gone) are recognised and removed.  Nothing is ever
created in, or changed of, the caller's own network namespace: veth pairs are created directly inside the
namespaces, addresses exist only on those links.  Deleting a namespace deletes its links.

Python API::

    with netns.topology(["h0", "r1", "r2", "r3"]) as net:
        p = net.popen("h0", ["python", "-c", "..."])      # subprocess.Popen inside h0
        net.addr("h0")                                    # '10.213.0.1'
        net.cut("r1"); net.restore("r1")                  # unplug / replug r1's cable
    # every namespace, link and process started through ``net`` is gone here (also on error / atexit)

CLI (for the user script and for a look by hand)::

    deploy/netns.py check                 # prints why namespaces cannot be made, exit 1; or 'ok'
    deploy/netns.py list                  # namespaces of this prefix
    deploy/netns.py cleanup               # remove those of dead runs (all with --all)
"""

from __future__ import annotations

import atexit
import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from itertools import count

PREFIX = "misc"
SUBNET = "10.213.0"  # /24, only ever configured inside the namespaces made here
NAME_RE = re.compile(rf"^{PREFIX}-(?P<host>[a-z][a-z0-9]{{0,7}})-(?P<pid>\d+)-(?P<n>\d+)$")
HOST_RE = re.compile(r"^[a-z][a-z0-9]{0,7}$")
BRIDGE = "br"
_seq = count()


class NetnsError(RuntimeError):
    pass


def _ip(*args: str, check: bool = True, timeout: float = 20.0) -> subprocess.CompletedProcess[str]:
    p = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {p.stderr.strip() or p.returncode}")
    return p


def unavailable_reason() -> str | None:
    """Why namespaces cannot be made here (None when they can): not root, no ``ip``, not permitted."""
    if sys.platform != "linux":
        return f"network namespaces need Linux (this is {sys.platform})"
    if shutil.which("ip") is None:
        return "the 'ip' command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"{PREFIX}-probe-{os.getpid()}-{next(_seq)}"
    try:
        p = _ip("netns", "add", probe, check=False)
        if p.returncode != 0:
            return f"cannot create a network namespace: {p.stderr.strip()}"
        p = _ip("-n", probe, "link", "add", "a0", "type", "veth", "peer", "name", "b0", check=False)
        if p.returncode != 0:
            return f"cannot create a veth pair: {p.stderr.strip()}"
        p = _ip("-n", probe, "link", "add", "br0", "type", "bridge", check=False)
        if p.returncode != 0:
            return f"cannot create a bridge: {p.stderr.strip()}"
    except (OSError, subprocess.SubprocessError) as e:
        return f"cannot run ip: {e}"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


def namespaces(prefix: str = PREFIX) -> list[str]:
    """Names of existing namespaces made by this module (any run)."""
    p = _ip("netns", "list", check=False)
    names = [line.split()[0] for line in p.stdout.splitlines() if line.strip()]
    return [n for n in names if n.startswith(f"{prefix}-") and NAME_RE.match(n)]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def cleanup_stale(everything: bool = False) -> list[str]:
    """Remove namespaces of this prefix left by runs whose process is gone (or all, ``everything``)."""
    removed = []
    for name in namespaces():
        m = NAME_RE.match(name)
        assert m is not None
        pid = int(m.group("pid"))
        if everything or (pid != os.getpid() and not _pid_alive(pid)):
            _kill_ns_pids(name)
            _ip("netns", "del", name, check=False)
            removed.append(name)
    return removed


def _kill_ns_pids(ns: str) -> None:
    """Kill what still runs inside one of OUR namespaces (a process keeps a deleted namespace alive)."""
    p = _ip("netns", "pids", ns, check=False)
    for tok in p.stdout.split():
        if tok.isdigit():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(int(tok), signal.SIGKILL)


@dataclass(frozen=True)
class Host:
    name: str  # logical name: h0, r1, ...
    ns: str  # namespace name
    addr: str  # its address on the link
    port: str  # the switch-side end of its veth (inside the bridge namespace)
    ifname: str = "eth0"  # its end of the veth (inside its namespace)


@dataclass
class Topology:
    """Namespaces joined by a switch; use :func:`topology` (or :func:`build` + :meth:`teardown`)."""

    tag: str
    bridge_ns: str
    hosts: dict[str, Host]
    prefix_len: int = 24
    procs: list[subprocess.Popen] = field(default_factory=list)
    torn_down: bool = False

    def host(self, name: str) -> Host:
        try:
            return self.hosts[name]
        except KeyError:
            raise NetnsError(f"no host {name!r} (have {', '.join(self.hosts)})") from None

    def addr(self, name: str) -> str:
        return self.host(name).addr

    def ns(self, name: str) -> str:
        return self.host(name).ns

    def argv(self, name: str, argv: Sequence[str]) -> list[str]:
        """The command line running ``argv`` inside host ``name``."""
        return ["ip", "netns", "exec", self.ns(name), *argv]

    def popen(self, name: str, argv: Sequence[str], **kw) -> subprocess.Popen:
        """Start ``argv`` inside host ``name`` (own process group); stopped at teardown at the latest."""
        kw.setdefault("start_new_session", True)
        p = subprocess.Popen(self.argv(name, argv), **kw)
        self.procs.append(p)
        return p

    def run(self, name: str, argv: Sequence[str], timeout: float = 30.0, **kw) -> subprocess.CompletedProcess:
        kw.setdefault("capture_output", True)
        kw.setdefault("text", True)
        return subprocess.run(self.argv(name, argv), timeout=timeout, **kw)

    def stop(self, p: subprocess.Popen, timeout: float = 5.0) -> int:
        """SIGTERM the process group of ``p`` (started by :meth:`popen`), SIGKILL after ``timeout``."""
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=timeout)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)  # leftovers of its group
        return p.returncode

    def cut(self, name: str) -> None:
        """Unplug host ``name``: its switch port goes down; its own interface keeps its address and
        routes (as with a pulled cable, its sockets see no error, packets are just lost)."""
        _ip("-n", self.bridge_ns, "link", "set", self.host(name).port, "down")

    def restore(self, name: str) -> None:
        _ip("-n", self.bridge_ns, "link", "set", self.host(name).port, "up")

    def is_cut(self, name: str) -> bool:
        p = _ip("-n", self.bridge_ns, "-o", "link", "show", self.host(name).port)
        flags = p.stdout.split("<", 1)[1].split(">", 1)[0].split(",") if "<" in p.stdout else []
        return "UP" not in flags

    def teardown(self) -> None:
        """Stop every process started here, delete every namespace (and so every link).  Idempotent."""
        if self.torn_down:
            return
        for p in reversed(self.procs):
            with contextlib.suppress(Exception):
                self.stop(p, timeout=3.0)
        for ns in [*(h.ns for h in self.hosts.values()), self.bridge_ns]:
            _kill_ns_pids(ns)
            _ip("netns", "del", ns, check=False)
        self.torn_down = True

    def remaining(self) -> list[str]:
        """Namespaces of this topology that still exist (empty after teardown)."""
        mine = {h.ns for h in self.hosts.values()} | {self.bridge_ns}
        return [n for n in namespaces() if n in mine]


def build(host_names: Sequence[str] = ("h0", "r1", "r2", "r3"), subnet: str = SUBNET) -> Topology:
    """Make the namespaces, the switch and one veth link per host.  On any error everything made so far
    is removed again.  Call :meth:`Topology.teardown` (or use :func:`topology`)."""
    if len(set(host_names)) != len(host_names) or not host_names:
        raise NetnsError(f"host names must be distinct and non-empty: {host_names}")
    for h in host_names:
        if not HOST_RE.match(h) or h == BRIDGE:
            raise NetnsError(f"bad host name {h!r}: a lowercase letter then up to 7 letters/digits, not 'br'")
    if len(host_names) > 250:
        raise NetnsError("at most 250 hosts on a /24")
    if not re.fullmatch(r"10\.\d{1,3}\.\d{1,3}|192\.168\.\d{1,3}|172\.(1[6-9]|2\d|3[01])\.\d{1,3}", subnet):
        raise NetnsError(f"subnet {subnet!r} must be the first three octets of a private /24")
    cleanup_stale()
    tag = f"{os.getpid()}-{next(_seq)}"
    hosts = {
        h: Host(name=h, ns=f"{PREFIX}-{h}-{tag}", addr=f"{subnet}.{i + 1}", port=f"p-{h}")
        for i, h in enumerate(host_names)
    }
    topo = Topology(tag=tag, bridge_ns=f"{PREFIX}-{BRIDGE}-{tag}", hosts=hosts)
    atexit.register(topo.teardown)
    try:
        _ip("netns", "add", topo.bridge_ns)
        _ip("-n", topo.bridge_ns, "link", "set", "lo", "up")
        _ip("-n", topo.bridge_ns, "link", "add", "br0", "type", "bridge")
        _ip("-n", topo.bridge_ns, "link", "set", "br0", "up")
        for h in hosts.values():
            _ip("netns", "add", h.ns)
            _ip("-n", h.ns, "link", "set", "lo", "up")
            # Both ends are created directly inside the namespaces: never in the caller's namespace.
            _ip("-n", topo.bridge_ns, "link", "add", h.port, "type", "veth", "peer", "name", h.ifname,
                "netns", h.ns)
            _ip("-n", topo.bridge_ns, "link", "set", h.port, "master", "br0")
            _ip("-n", topo.bridge_ns, "link", "set", h.port, "up")
            _ip("-n", h.ns, "addr", "add", f"{h.addr}/{topo.prefix_len}", "dev", h.ifname)
            _ip("-n", h.ns, "link", "set", h.ifname, "up")
        _wait_links_up(topo)
    except BaseException:
        topo.teardown()
        raise
    return topo


def _wait_links_up(topo: Topology, timeout: float = 10.0) -> None:
    """Wait until every host's interface and switch port is operationally up."""
    end = time.monotonic() + timeout
    while True:
        down = [h.name for h in topo.hosts.values()
                if not (_oper_up(h.ns, h.ifname) and _oper_up(topo.bridge_ns, h.port))]
        if not down:
            return
        if time.monotonic() > end:
            raise NetnsError(f"links did not come up: {down}")
        time.sleep(0.05)


def _oper_up(ns: str, ifname: str) -> bool:
    p = _ip("-n", ns, "-o", "link", "show", ifname, check=False)
    return "state UP" in p.stdout


@contextlib.contextmanager
def topology(host_names: Sequence[str] = ("h0", "r1", "r2", "r3"), subnet: str = SUBNET) -> Iterator[Topology]:
    """:func:`build` ... :meth:`Topology.teardown`, also on error."""
    topo = build(host_names, subnet)
    try:
        yield topo
    finally:
        topo.teardown()


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("check", help="can namespaces be made here?")
    sub.add_parser("list", help="namespaces of this prefix")
    c = sub.add_parser("cleanup", help="remove namespaces of dead runs")
    c.add_argument("--all", action="store_true", help="also those of running runs")
    args = ap.parse_args(argv)
    if args.cmd == "check":
        reason = unavailable_reason()
        print(reason or "ok")
        return 1 if reason else 0
    if args.cmd == "list":
        for n in namespaces():
            print(n)
        return 0
    for n in cleanup_stale(everything=args.all):
        print(f"removed {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["Host", "NetnsError", "Topology", "build", "cleanup_stale", "namespaces", "topology",
           "unavailable_reason"]
