"""Across hosts made of network namespaces (deploy/netns.py): h0 = router host, r1..r3 = robot hosts, joined
by veth links and a bridge.

- the harness with raw zenoh sessions: a router in h0 and a client in each of r1..r3; r1's link is cut for
  5 s and comes back;
- the real processes (deploy/multihost.py's ``Deployment``: misc-mapstore and misc-world in h0, one
  misc-agent in each robot host): the paper plan is covered with mutual TLS and access control on; then a
  session without credentials gets no reply from the store and its writes change nothing, and a robot
  writing another robot's keys is refused; r1's link cut for 5 s mid-run: robot 1 rejoins, the run
  completes and its final replica equals the store's grid; the user script on a small map.

Needs root, iproute2 and namespace support: skipped with the reason otherwise.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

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
    assert gone is not None, "the router never noticed that r1 went away"  # within the 5 s wait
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


# The router of the TLS test: a tick of 1 KB at 10 Hz on the key the robots subscribe; once the trigger file
# exists, a burst of 256 such puts (256 KB) right away, as when a snapshot or a batch of relayed deltas is
# on its way to a robot at the moment its link is cut.
TLS_ROUTER_CHILD = r"""
import os, sys, threading, time, zenoh
trigger = sys.argv[1]
s = zenoh.open(zenoh.Config.from_json5(sys.stdin.read()))
out = threading.Lock()
def say(*a):
    with out:
        print(*a, flush=True)
sub = s.declare_subscriber("misc/net/robot/*/delta", lambda x: say("ping", str(x.key_expr).split("/")[3]))
liv = s.liveliness().declare_subscriber("misc/net/robot/*",
    lambda x: say("alive" if x.kind == zenoh.SampleKind.PUT else "gone", str(x.key_expr).split("/")[3]))
say("up")
pad, n, burst = b"x" * 1000, 0, False
try:
    while True:
        if not burst and os.path.exists(trigger):
            burst = True
            for _ in range(256):
                s.put("misc/net/tick", pad, congestion_control=zenoh.CongestionControl.DROP)
            say("burst")
        s.put("misc/net/tick", pad); n += 1; time.sleep(0.1)
except KeyboardInterrupt:
    pass
finally:
    sub.undeclare(); liv.undeclare(); s.close()
"""


def test_tls_router_drops_a_cut_robot_while_the_cut_lasts_with_data_on_its_way(net, tmp_path) -> None:
    """Issue 11 item 14, the root cause: when a robot's link is cut, the router's RX task expires it after
    the robot's 1 s lease and closes the link; a TLS link's close flushes the TLS stream under its write
    lock, with no time limit, so with the kernel's send buffer to the robot full (data on its way when the
    cable went) the close, and with it the robot's liveliness token, waited until the link came back
    (router debug log: "RX task failed: ... expired after 1000 milliseconds" 0.98 s after the cut,
    "Closing transport with peer" only 2.2 s after the restore).  The shipped router configs give the
    router's links a send buffer (``so_sndbuf``) that holds far more than a robot gets in a lease: the
    256 KB on its way to r1 here fit, the close does not wait, and the token goes while the cut lasts.
    With the kernel's autotuned buffer (tens of KB for a robot's small flow) the token went only after
    the restore."""
    _, files = mh.configs("mtls", tmp_path, net.addr("h0"), ["1", "2"])
    trigger = tmp_path / "burst"
    router = start(net, "h0", TLS_ROUTER_CHILD,
                   Path(files["store"]).read_text(), str(trigger))
    assert router.wait(lambda w: w == ["up"], 20), "router did not start"
    ping = ROBOT_CHILD.replace("/ping", "/delta")  # a key the robots may write under the ACL
    robots = {r: start(net, f"r{r}", ping, Path(files[r]).read_text(), r) for r in ("1", "2")}
    for r, lines in robots.items():
        assert router.wait(pinged(r), 30), f"no ping from robot {r}"
        assert lines.wait(lambda w: w[:1] == ["tick"], 10), f"robot {r} gets no ticks"
    time.sleep(1.0)

    net.cut("r1")
    cut_at = time.monotonic()
    trigger.write_text("now")
    assert router.wait(lambda w: w == ["burst"], 10, since=cut_at), "the router did not send the burst"
    gone = router.wait(lambda w: w == ["gone", "1"], max(0.1, cut_at + 5.0 - time.monotonic()), since=cut_at)
    time.sleep(max(0.0, cut_at + 5.0 - time.monotonic()))
    net.restore("r1")
    restored_at = time.monotonic()
    late = gone or router.wait(lambda w: w == ["gone", "1"], 20, since=cut_at)
    assert gone is not None and gone < restored_at, (
        "the router kept r1's token for the whole 5 s cut: "
        + (f"it went {late - restored_at:.1f} s after the link came back" if late else "it never went"))
    assert router.wait(lambda w: w == ["alive", "1"], 20, since=restored_at) is not None
    assert router.wait(pinged("1"), 20, since=restored_at) is not None, "r1 did not come back"
    assert router.where(pinged("2"), since=cut_at + 1.5), "r2 was held up by r1's cut"
    print(f"r1 (mTLS, 256 KB on its way): gone {gone - cut_at:.2f} s after the cut")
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


# ------------------------------------------------------------- the real processes across the hosts

mh = _load("misc_deploy_multihost", DEPLOY / "multihost.py")
ROBOTS = ["1", "2", "3"]

# A child run inside a namespace: opens a session with the given config (it may fail: no credentials),
# asks the store for a snapshot, puts the given deltas; prints what happened as JSON.
PROBE = r"""
import json, sys, time, zenoh
from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.lattice import Delta
from misc_mapstore.protocol.messages import SyncRequest
conf, run, puts = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
out = {"opened": False}
try:
    s = zenoh.open(zenoh.Config.from_file(conf))
except Exception as e:
    out["error"] = f"{type(e).__name__}: {e}"
    print(json.dumps(out)); sys.exit(0)
out["opened"] = True
k = Keys(run)
try:
    time.sleep(0.5)  # the router tells us where the subscribers and queryables are
    out["replies"] = sum(1 for r in s.get(k.sync, payload=wire.encode(SyncRequest({}, True)), timeout=2.0)
                         if r.ok is not None)
    for key_robot, writer, seq, r, c, v in puts:
        s.put(k.delta(key_robot), wire.encode(Delta(writer, seq, ((r, c, v),))))
    time.sleep(1.0)
finally:
    s.close()
print(json.dumps(out))
"""


def probe(d, host: str, config: str, puts: list) -> dict:
    p = d.child(host, PROBE, config, d.run, json.dumps(puts), timeout=60)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.fixture
def hosts(tmp_path) -> Iterator:
    """The four hosts; a :class:`mh.Deployment` made on them is stopped at the end (also on failure)."""
    made: list = []
    with netns.topology(["h0", "r1", "r2", "r3"]) as topo:

        def deploy(security: str, map_name: str = "paper", run: str = "mh"):
            d = mh.Deployment.make(topo, tmp_path / f"{run}-{security}", security=security, robots=ROBOTS,
                                   run=run, map_name=map_name)
            made.append(d)
            return d

        try:
            yield deploy
        finally:
            for d in made:
                d.stop_all()
    assert topo.remaining() == [], "namespaces left after teardown"


def run_to_end(d, report: Path, timeout: float, **world) -> dict:
    d.start_store()
    d.start_world(report, **world)
    d.start_agents(dump=True)
    rc_world = d.wait_world(timeout)
    assert rc_world == 0, f"world exit {rc_world}:\n{d.log('misc-world')[-3000:]}"
    return json.loads(report.read_text())


@pytest.mark.slow
def test_paper_plan_with_mutual_tls_and_access_control_across_hosts(hosts, tmp_path) -> None:
    """(a) the paper plan (physics engine, lockstep) is covered with the store and world on h0 and one
    agent on each robot host, (c) with mutual TLS and access control on; then, against the real store:
    (d) a session without credentials gets no reply and its writes change nothing, (e) robot 2 writing
    robot 1's keys (or claiming robot 1's id on its own key) is refused, while its own write is taken;
    (f) the operator (``ctl`` certificate) gets the world's report from its queryable under the ACL."""
    d = hosts("mtls")
    t0 = time.monotonic()
    asking = d.start_query("report", "ctl", timeout=170)  # the operator asks for the report under the ACL
    rep = run_to_end(d, tmp_path / "report.json", 150, rejoin_grace=30)
    took = time.monotonic() - t0
    got = d.query_result(asking)
    assert got is not None, "no reply from the world's report queryable to the ctl identity under the ACL"
    assert got["schema"] == "misc-report/1" and got["map"] == "paper"
    assert rep["complete"] and rep["covered_cells"] == rep["coverable_cells"] == 1119
    assert rep["engine"] == "physics"
    assert all(r["status"] != "failed" for r in rep["robots"].values()), rep["events"]
    exits = d.wait_agents(30)
    assert exits == {r: 0 for r in ROBOTS}, exits
    grid0, v0 = d.store_snapshot()
    for r, chk in d.compare_replicas(grid0, v0).items():
        assert chk.equal, f"robot {r}: {chk.describe()}"

    # a cell the store holds below COVERED (a wall): a write that gets in would raise it
    r_, c_ = (int(x) for x in np.argwhere(grid0 < 3)[0])
    forged = [["1", "1", v0["1"] + 1, r_, c_, 3]]
    # (d) no credentials: a TLS client that trusts the CA but shows no certificate, and a plain TCP one
    no_cert = mh.render("robot-tls", tmp_path / "no-cert.json5", ROUTER=d.ep, CERT_DIR=str(d.work / "certs"),
                        CONNECT_TIMEOUT_MS="2000")
    plain = mh.render("robot", tmp_path / "plain.json5", ROUTER=d.ep.replace("tls/", "tcp/"),
                      CONNECT_TIMEOUT_MS="2000")
    for cfg in (no_cert, plain):
        out = probe(d, "r2", cfg, forged)
        assert not out["opened"] and out.get("replies", 0) == 0, out  # the router lets it in nowhere
    # (e) robot 2, with its own valid certificate: robot 1's key, and its own key with robot 1's id
    out = probe(d, "r2", d.files["2"], [["1", "1", v0["1"] + 1, r_, c_, 3], ["2", "1", v0["1"] + 1, r_, c_, 3]])
    assert out["opened"] and out["replies"] == 1, out  # it may read the map
    grid1, v1 = d.store_snapshot()
    assert np.array_equal(grid1, grid0) and v1 == v0, "a refused write reached the store"
    # the control: robot 2's write on its own key, as itself, is taken
    out = probe(d, "r2", d.files["2"], [["2", "2", v0["2"] + 1, r_, c_, 3]])
    grid2, v2 = d.store_snapshot()
    assert v2["2"] == v0["2"] + 1 and grid2[r_, c_] == 3, (v0, v2)
    print(f"paper plan across hosts (mTLS + ACL, physics, lockstep): {took:.1f} s, {rep['ticks']} ticks")


@pytest.mark.slow
def test_link_cut_for_5s_mid_run_robot_rejoins_and_its_replica_equals_the_store(hosts, tmp_path) -> None:
    """(b) r1's link is cut for 5 s mid-run and restored: the world takes robot 1 for lost (the others go
    on), it rejoins at its body's cell when the link is back, the run completes, and robot 1's final
    replica equals the store's grid (same version vector).  The realtime clock (25 ms a tick, grid
    engine) keeps the run going while r1 is away, as the real world would."""
    d = hosts("mtls", run="cut")
    report = tmp_path / "report.json"
    d.start_store()
    d.start_world(report, rejoin_grace=30, extra=["--engine", "grid", "--clock", "realtime", "--rtf", "20"])
    d.start_agents(dump=True)
    started = d.wait_run_started(60)
    assert started is not None, d.log("misc-world")[-3000:]
    time.sleep(max(0.0, started + 3.0 - time.monotonic()))
    assert d.procs["misc-world"].poll() is None, "the run ended before the cut"
    d.net.cut("r1")
    time.sleep(5.0)
    d.net.restore("r1")
    assert d.wait_world(120) == 0, d.log("misc-world")[-3000:]
    rep = json.loads(report.read_text())
    assert rep["complete"], rep["uncovered"]
    ev = [e for e in rep["events"] if e.get("robot") == "1"]
    assert "link back" in d.log("misc-agent-1"), d.log("misc-agent-1")[-3000:]  # the cut was felt
    lost = next((e for e in ev if e["event"] in ("lost", "deadline")), None)
    back = next((e for e in ev if e["event"] == "rejoin"), None)
    # Deterministic by design (issue 11 item 14): the router expires robot 1's link after the lease robot 1
    # announced (1 s; Zenoh's receiving side uses the other side's lease), and the world fails it then
    # ("lost"); should that token event not reach the world in time, the world's deadline under every
    # clock (--deadline, 2 s, here the realtime clock) fails the silent robot anyway ("deadline").  The 5 s
    # cut is longer than both, so robot 1 is always lost, and it rejoins within --rejoin-grace.
    assert lost is not None, ev
    assert back is not None and back["tick"] > lost["tick"], ev
    assert "rejoined at" in d.log("misc-agent-1")
    assert rep["robots"]["1"]["status"] != "failed", ev
    exits = d.wait_agents(30)
    assert exits["1"] == 0, d.log("misc-agent-1")[-3000:]
    grid, versions = d.store_snapshot()
    chk = d.compare_replicas(grid, versions)["1"]
    assert chk.equal and not chk.behind, chk.describe()
    print(f"r1 cut for 5 s: lost at tick {lost and lost['tick']}, rejoined at tick {back and back['tick']}, "
          f"run over at tick {rep['ticks']}")


@pytest.mark.slow
@pytest.mark.parametrize("security", ["none", "userpass"])
def test_multihost_script_covers_a_small_map(security: str, tmp_path: Path) -> None:
    """deploy/multihost.py as a user runs it: misc-mapstore + misc-world in h0, one misc-agent in each of
    r1..r3; every robot's replica checked against the store's grid."""
    report = tmp_path / "report.json"
    p = subprocess.run([sys.executable, str(DEPLOY / "multihost.py"), "--map", "tee1", "--robots", "3",
                        "--security", security, "--report", str(report), "--logs", str(tmp_path / "logs"),
                        "--check-replicas", "--timeout", "120"], capture_output=True, text=True, timeout=200)
    assert p.returncode == 0, p.stdout + p.stderr
    rep = json.loads(report.read_text())
    assert rep["complete"] is True and rep["covered_cells"] == rep["coverable_cells"]
    assert "complete=True" in p.stdout
    assert p.stdout.count("replica equals the store's grid") == 3, p.stdout
