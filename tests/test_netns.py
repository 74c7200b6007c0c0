"""The network-namespace harness (deploy/netns.py) with raw zenoh sessions: a router in h0 and a client in
each of r1..r3 talk over veth links and a bridge; r1's link is cut for 5 s and comes back.

Needs root, iproute2 and namespace support: skipped with the reason otherwise.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look the module up
    spec.loader.exec_module(mod)
    return mod


netns = _load("misc_deploy_netns", DEPLOY / "netns.py")
rc = _load("misc_render_config", DEPLOY / "render-config.py")

REASON = netns.unavailable_reason()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(REASON is not None, reason=f"no network namespaces: {REASON}")]

PORT = 7447
RUN = "net"

ROUTER_CHILD = r"""
import sys, threading, time, zenoh
s = zenoh.open(zenoh.Config.from_json5(sys.stdin.read()))
out = threading.Lock()
def say(*a):
    with out:
        print(*a, flush=True)
sub = s.declare_subscriber("misc/net/robot/*/ping", lambda x: say("ping", str(x.key_expr).split("/")[3], x.payload.to_string()))
liv = s.liveliness().declare_subscriber("misc/net/robot/*",
    lambda x: say("alive" if x.kind == zenoh.SampleKind.PUT else "gone", str(x.key_expr).split("/")[3]))
say("up")
n = 0
try:
    while True:
        s.put("misc/net/tick", str(n)); n += 1; time.sleep(0.1)
except KeyboardInterrupt:
    pass
finally:
    sub.undeclare(); liv.undeclare(); s.close()
"""

ROBOT_CHILD = r"""
import signal, sys, time, zenoh
signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
me = sys.argv[1]
s = zenoh.open(zenoh.Config.from_json5(sys.stdin.read()))
tok = s.liveliness().declare_token(f"misc/net/robot/{me}")
sub = s.declare_subscriber("misc/net/tick", lambda x: print("tick", x.payload.to_string(), flush=True))
print("up", flush=True)
n = 0
try:
    while True:
        s.put(f"misc/net/robot/{me}/ping", str(n)); n += 1; time.sleep(0.1)
finally:
    tok.undeclare(); sub.undeclare(); s.close()
"""


class Lines:
    """Lines a child prints, collected by a thread, with timestamps."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self._lock = threading.Lock()
        self.items: list[tuple[float, list[str]]] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._lock:
                self.items.append((time.monotonic(), line.split()))

    def where(self, pred: Callable[[list[str]], bool], since: float = 0.0) -> list[tuple[float, list[str]]]:
        with self._lock:
            return [(t, w) for t, w in self.items if t >= since and pred(w)]

    def wait(self, pred: Callable[[list[str]], bool], timeout: float, since: float = 0.0) -> float | None:
        """Time of the first line matching ``pred`` after ``since``, waiting up to ``timeout``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            hits = self.where(pred, since)
            if hits:
                return hits[0][0]
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        hits = self.where(pred, since)
        return hits[0][0] if hits else None


def start(net, host: str, script: str, config: str, *args: str) -> Lines:
    p = net.popen(host, [sys.executable, "-c", script, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                  text=True)
    assert p.stdin is not None
    p.stdin.write(config)
    p.stdin.close()
    return Lines(p)


def pinged(robot: str) -> Callable[[list[str]], bool]:
    return lambda w: w[:2] == ["ping", robot]


@pytest.fixture
def net() -> Iterator:
    with netns.topology(["h0", "r1", "r2", "r3"]) as topo:
        yield topo
    assert topo.remaining() == [], "namespaces left after teardown"


def test_topology_addresses_only_inside_namespaces(net) -> None:
    assert [net.addr(h) for h in ("h0", "r1", "r2", "r3")] == [f"10.213.0.{i}" for i in range(1, 5)]
    for h in ("h0", "r1"):
        out = net.run(h, ["ip", "-o", "-4", "addr", "show"]).stdout
        assert f"{net.addr(h)}/24" in out and "127.0.0.1/8" in out
    host_addrs = subprocess.run(["ip", "-o", "-4", "addr", "show"], capture_output=True, text=True, timeout=10).stdout
    assert "10.213.0." not in host_addrs, "the caller's namespace must not get an address of the test links"
    net.cut("r2")
    assert net.is_cut("r2")
    net.restore("r2")
    assert not net.is_cut("r2")


def test_router_and_robots_across_the_bridge_survive_a_5s_cut(net) -> None:
    router_ep = f"tcp/{net.addr('h0')}:{PORT}"
    router = start(net, "h0", ROUTER_CHILD,
                   rc.render(rc.template_path("router").read_text(), {"LISTEN": f"tcp/0.0.0.0:{PORT}"}))
    assert router.wait(lambda w: w == ["up"], 20), "router did not start"
    robot_cfg = rc.render(rc.template_path("robot").read_text(), {"ROUTER": router_ep})
    robots = {r: start(net, f"r{r}", ROBOT_CHILD, robot_cfg, r) for r in ("1", "2", "3")}
    for r, lines in robots.items():
        assert router.wait(pinged(r), 30), f"no ping from robot {r}"
        assert lines.wait(lambda w: w[:1] == ["tick"], 10), f"robot {r} gets no ticks"

    net.cut("r1")
    cut_at = time.monotonic()
    # The router drops r1 once its 1 s lease runs out; r2 and r3 go on.
    gone = router.wait(lambda w: w == ["gone", "1"], 5, since=cut_at)
    assert gone is not None, "the router never noticed that r1 went away"
    assert gone - cut_at < 2.5, f"r1 noticed gone only after {gone - cut_at:.1f} s (lease 1 s)"
    time.sleep(max(0.0, cut_at + 5.0 - time.monotonic()))
    late = cut_at + 1.5  # after the lease, nothing of r1 may arrive any more
    assert router.where(pinged("1"), since=late) == []
    assert router.where(pinged("2"), since=late) and router.where(pinged("3"), since=late)

    net.restore("r1")
    restored_at = time.monotonic()
    back = router.wait(pinged("1"), 20, since=restored_at)
    assert back is not None, "r1 did not come back after its link was restored"
    assert router.wait(lambda w: w == ["alive", "1"], 10, since=restored_at) is not None
    assert robots["1"].wait(lambda w: w[:1] == ["tick"], 10, since=back) is not None
    print(f"r1: gone after {gone - cut_at:.2f} s, back {back - restored_at:.2f} s after the link came up")

    for lines in (*robots.values(), router):
        net.stop(lines.proc)


def test_teardown_on_error_and_stale_cleanup() -> None:
    with pytest.raises(RuntimeError, match="boom"), netns.topology(["h0", "r1"]) as topo:
        topo.popen("r1", ["sleep", "30"])
        raise RuntimeError("boom")
    assert topo.remaining() == []
    # A namespace of a crashed earlier run (its pid is gone) is removed by the next build.
    dead = subprocess.Popen(["true"])
    dead.wait(timeout=10)
    stale = f"{netns.PREFIX}-h0-{dead.pid}-0"
    subprocess.run(["ip", "netns", "add", stale], check=True, timeout=10)
    try:
        assert stale in netns.namespaces()
        with netns.topology(["h0"]) as topo:
            assert stale not in netns.namespaces()
        assert topo.remaining() == []
    finally:
        subprocess.run(["ip", "netns", "del", stale], capture_output=True, timeout=10)


@pytest.mark.slow
@pytest.mark.parametrize("security", ["none", "mtls", "userpass"])
def test_real_processes_cover_a_small_map_across_hosts(security: str, tmp_path: Path) -> None:
    """deploy/multihost.py: misc-mapstore + misc-world in h0, one misc-agent in each of r1..r3."""
    mh = _load("misc_deploy_multihost", DEPLOY / "multihost.py")
    if security != "none" and not mh.world_takes_zenoh_config():
        pytest.skip("misc-world run has no --zenoh-config yet: TLS/ACL runs need it")
    report = tmp_path / "report.json"
    p = subprocess.run([sys.executable, str(DEPLOY / "multihost.py"), "--map", "tee1", "--robots", "3",
                        "--security", security, "--report", str(report), "--logs", str(tmp_path / "logs"),
                        "--timeout", "120"], capture_output=True, text=True, timeout=200)
    assert p.returncode == 0, p.stdout + p.stderr
    import json

    rep = json.loads(report.read_text())
    assert rep["complete"] is True and rep["covered_cells"] == rep["coverable_cells"]
    assert "complete=True" in p.stdout
