#!/usr/bin/env python3
"""Run one MISC system across throw-away network namespaces: h0 holds misc-mapstore (with the router) and
misc-world, r1..rK one misc-agent each; they talk only over veth links through a bridge (deploy/netns.py).

    sudo deploy/multihost.sh [--map paper] [--robots 3] [--security none|mtls|userpass]
                             [--cut r1@6:5] [--rejoin-grace 30] [--check-replicas]
                             [--report FILE] [--logs DIR] [--timeout 900] [--world-args "..."]

``--cut HOST@AT:FOR`` unplugs HOST's link AT seconds after the run started (the world's "run ... starts"
line), for FOR seconds (repeatable).  ``--rejoin-grace S`` (default 30) is how long the world keeps a lost
robot's body and slot for it to come back.  ``--check-replicas``: every agent writes its final replica
(``misc-agent --dump-map``); after the run each one is compared with the store's grid and version vector
(a ``map/sync`` snapshot query from h0 as the ``ctl`` identity).  A replica that is not the store's grid
makes the exit status 1, unless it is merely behind the store (deltas that reached the store after that
agent had left, e.g. those a robot coming back after the end of the run pushed again).
Exit status: the world's (0 = coverage complete), 77 when namespaces cannot be made here, 2 on bad input.
Everything (namespaces, links, processes) is removed at the end, also on error or Ctrl-C.

Python API (the multi-host tests use it)::

    with netns.topology(["h0", "r1", "r2", "r3"]) as net:
        d = Deployment.make(net, work_dir, security="mtls", robots=["1", "2", "3"], run="t", map_name="paper")
        d.start_store(); d.start_world(report); d.start_agents(dump=True)
        d.wait_world(120); d.wait_agents(30)
        grid, versions = d.store_snapshot()
        d.compare_replicas(grid, versions)   # {robot: ReplicaCheck (equal, behind, ...)}
"""

from __future__ import annotations

import argparse
import base64
import importlib.util
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
PORT = 7447


def _load(name: str, path: Path):
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


netns = _load("misc_deploy_netns", HERE / "netns.py")
rc = _load("misc_render_config", HERE / "render-config.py")


@dataclass(frozen=True)
class Cut:
    host: str
    at: float
    duration: float


def parse_cut(text: str) -> Cut:
    try:
        host, rest = text.split("@", 1)
        at, dur = rest.split(":", 1)
        return Cut(host, float(at), float(dur))
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad --cut {text!r}: expected HOST@AT:FOR, e.g. r1@6:5") from None


def tool(name: str) -> str:
    """The console script ``name`` of this environment (next to the running python), else on PATH."""
    p = Path(sys.executable).parent / name
    if p.exists():
        return str(p)
    found = shutil.which(name)
    if found is None:
        raise SystemExit(f"multihost: {name} not found (run through 'uv run' in the project)")
    return found


def render(template: str, out: Path, **values: str) -> str:
    out.write_text(rc.render(rc.template_path(template).read_text(), values))
    return str(out)


def configs(security: str, work: Path, h0: str, robots: list[str]) -> tuple[str, dict[str, str]]:
    """(router endpoint as robots see it, {identity: config file}) for ``security``; identities are the
    robot ids, ``store``, ``world`` and ``ctl`` (the last two reach the router over loopback)."""
    scheme = "tcp" if security in ("none", "userpass") else "tls"
    ep = f"{scheme}/{h0}:{PORT}"
    local = f"{scheme}/127.0.0.1:{PORT}"
    files: dict[str, str] = {}
    listen = f"{scheme}/0.0.0.0:{PORT}"
    if security == "none":
        files["store"] = render("router", work / "router.json5", LISTEN=listen)
        for who in ("world", "ctl"):
            files[who] = render("robot", work / f"{who}.json5", ROUTER=local)
        for r in robots:
            files[r] = render("robot", work / f"robot-{r}.json5", ROUTER=ep)
        return ep, files
    certs = work / "certs"
    if security == "mtls":
        subprocess.run([str(HERE / "make-certs.sh"), "-o", str(certs), "-s", f"IP:{h0}", *robots], check=True,
                       capture_output=True, timeout=120)
        files["store"] = render("router-mtls-acl", work / "router.json5", LISTEN=listen, ROBOTS=",".join(robots),
                                CERT_DIR=str(certs))
        for who in ("world", "ctl"):
            files[who] = render("robot-mtls", work / f"{who}.json5", ROUTER=local, IDENTITY=who,
                                CERT_DIR=str(certs))
        for r in robots:
            files[r] = render("robot-mtls", work / f"robot-{r}.json5", ROUTER=ep, ROBOT=r, CERT_DIR=str(certs))
        return ep, files
    creds = work / "credentials.txt"
    subprocess.run([str(HERE / "make-credentials.sh"), "-o", str(creds), *robots], check=True,
                   capture_output=True, timeout=60)
    files["store"] = render("router-userpass-acl", work / "router.json5", LISTEN=listen, ROBOTS=",".join(robots),
                            CREDENTIALS=str(creds))
    for who in ("world", "ctl"):
        files[who] = render("robot-userpass", work / f"{who}.json5", ROUTER=local, USER_NAME=who,
                            PASSWORD=rc.password_of(creds, who))
    for r in robots:
        files[r] = render("robot-userpass", work / f"robot-{r}.json5", ROUTER=ep, ROBOT=r,
                          PASSWORD=rc.password_of(creds, f"robot-{r}"))
    return ep, files


# A child (run inside a namespace): the store's grid and version vector, as JSON on stdout.
SNAPSHOT_CHILD = r"""
import base64, json, sys, zenoh
from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.messages import SyncReply, SyncRequest
conf, run = sys.argv[1], sys.argv[2]
s = zenoh.open(zenoh.Config.from_file(conf))
try:
    out = None
    for _ in range(10):
        for r in s.get(Keys(run).sync, payload=wire.encode(SyncRequest({}, True)), timeout=3.0):
            if r.ok is not None:
                rep = wire.decode(r.ok.payload.to_bytes(), SyncReply)
                if rep.snapshot is not None:
                    sn = rep.snapshot
                    out = {"rows": sn.rows, "cols": sn.cols, "cells": base64.b64encode(sn.cells).decode(),
                           "versions": sn.versions}
        if out is not None:
            break
    print(json.dumps(out))
finally:
    s.close()
"""


# A child (run inside a namespace, or as a unit's user: tests/unit_sandbox.py runs it too): ``CONF KEY
# TIMEOUT``; polls KEY with plain gets (no payload) until a reply that is JSON arrives or TIMEOUT s pass;
# prints {"reply": <the JSON>} or {"reply": null}.
QUERY_CHILD = r"""
import json, sys, time, zenoh
conf, key, timeout = sys.argv[1], sys.argv[2], float(sys.argv[3])
s = zenoh.open(zenoh.Config.from_file(conf))
out = None
try:
    end = time.monotonic() + timeout
    while out is None and time.monotonic() < end:
        for r in s.get(key, timeout=1.0):
            if r.ok is not None:
                try:
                    out = json.loads(r.ok.payload.to_string())
                except ValueError:
                    pass
        if out is None:
            time.sleep(0.2)
finally:
    s.close()
print(json.dumps({"reply": out}))
"""


@dataclass(frozen=True)
class ReplicaCheck:
    """A robot's final replica against the store: ``equal`` when the grids are; a replica whose version
    vector is ``behind`` the store's (deltas that reached the store after that agent left, e.g. a
    returning robot's re-pushed writes) may differ; one with the same vectors but another grid is wrong."""

    robot: str
    written: bool
    differing_cells: int = 0
    behind: dict[str, int] = field(default_factory=dict)  # writer -> deltas the store has and it lacks
    ahead: dict[str, int] = field(default_factory=dict)  # writer -> deltas it has and the store lacks

    @property
    def equal(self) -> bool:
        return self.written and self.differing_cells == 0 and not self.ahead

    @property
    def consistent(self) -> bool:
        """Nothing is wrong: equal, or merely behind the store (it left before the last writes came in)."""
        return self.written and not self.ahead and (self.differing_cells == 0 or bool(self.behind))

    def describe(self) -> str:
        if not self.written:
            return "no replica written"
        if self.equal:
            return "replica equals the store's grid"
        if self.ahead:
            return f"replica holds deltas the store lacks {self.ahead} ({self.differing_cells} cells differ): WRONG"
        if self.behind:
            return (f"replica is behind the store by deltas {self.behind} (they reached the store after this "
                    f"agent left; {self.differing_cells} cells differ)")
        return f"replica differs from the store's grid in {self.differing_cells} cells with the same versions: WRONG"


@dataclass
class Deployment:
    """The store, the world and the agents of one run on a :class:`netns.Topology` (see the module doc)."""

    net: object
    work: Path
    logs: Path
    security: str
    robots: list[str]
    run: str
    map_name: str
    ep: str
    files: dict[str, str]
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    dumps: dict[str, Path] = field(default_factory=dict)
    run_started: float | None = None

    @classmethod
    def make(cls, net, work: Path, *, security: str, robots: list[str], run: str, map_name: str,
             logs: Path | None = None) -> Deployment:
        logs = logs or work / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        ep, files = configs(security, work, net.addr("h0"), robots)
        return cls(net, work, logs, security, robots, run, map_name, ep, files)

    @property
    def scheme(self) -> str:
        return self.ep.split("/")[0]

    def start(self, host: str, name: str, argv: list[str]) -> subprocess.Popen:
        with open(self.logs / f"{name}.log", "w") as log:
            p = self.net.popen(host, argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        path = self.logs / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def start_store(self) -> subprocess.Popen:
        return self.start("h0", "misc-mapstore", [
            tool("misc-mapstore"), "--mode", "router", "--listen", f"{self.scheme}/0.0.0.0:{PORT}",
            "--zenoh-config", self.files["store"], "--run", self.run, "--map", self.map_name,
            "--data-dir", str(self.work / "store")])

    def start_world(self, report: Path, *, rejoin_grace: float = 30.0, extra: list[str] | None = None,
                    timeout: float = 60.0) -> subprocess.Popen:
        return self.start("h0", "misc-world", [
            tool("misc-world"), "run", "--map", self.map_name, "--robots", str(len(self.robots)), "--run", self.run,
            "--mode", "client", "--connect", f"{self.scheme}/127.0.0.1:{PORT}", "--zenoh-config", self.files["world"],
            "--rejoin-grace", f"{rejoin_grace:g}", "--report", str(report), *(extra or [])])

    def start_agents(self, *, dump: bool = False, extra: list[str] | None = None) -> None:
        for r in self.robots:
            argv = [tool("misc-agent"), "--robot", r, "--run", self.run, "--mode", "client", "--connect", self.ep,
                    "--zenoh-config", self.files[r], *(extra or [])]
            if dump:
                self.dumps[r] = self.work / f"replica-{r}.msgpack"
                argv += ["--dump-map", str(self.dumps[r])]
            self.start(f"r{r}", f"misc-agent-{r}", argv)

    def wait_run_started(self, timeout: float) -> float | None:
        """When the world logged that the run starts (monotonic time), waiting up to ``timeout`` s."""
        end = time.monotonic() + timeout
        while self.run_started is None and time.monotonic() < end:
            if f"run {self.run} starts" in self.log("misc-world"):
                self.run_started = time.monotonic()
                break
            if self.procs["misc-world"].poll() is not None:
                break
            time.sleep(0.05)
        return self.run_started

    def wait_world(self, timeout: float) -> int | None:
        try:
            return self.procs["misc-world"].wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def wait_agents(self, timeout: float) -> dict[str, int | None]:
        """Exit status of every agent (None: still running after ``timeout`` s, then stopped)."""
        end = time.monotonic() + timeout
        out: dict[str, int | None] = {}
        for r in self.robots:
            p = self.procs[f"misc-agent-{r}"]
            try:
                out[r] = p.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                out[r] = None
                self.net.stop(p)
        return out

    def child(self, host: str, script: str, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        return self.net.run(host, [sys.executable, "-c", script, *args], timeout=timeout)

    def start_query(self, leaf: str, identity: str = "ctl", timeout: float = 150.0,
                    host: str = "h0") -> subprocess.Popen:
        """A child on ``host`` asking ``misc/<run>/<leaf>`` as ``identity`` until a JSON reply comes
        (e.g. ``report``, at the latest while the world lingers after the run); see :meth:`query_result`."""
        return self.net.popen(host, [sys.executable, "-c", QUERY_CHILD, self.files[identity], f"misc/{self.run}/{leaf}",
                                     f"{timeout:g}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    @staticmethod
    def query_result(p: subprocess.Popen, timeout: float = 180.0):
        """The JSON reply a :meth:`start_query` child got (None: no reply)."""
        out, err = p.communicate(timeout=timeout)
        if p.returncode != 0 or not out.strip():
            raise RuntimeError(f"query child failed ({p.returncode}): {err[-2000:]}")
        return json.loads(out.strip().splitlines()[-1])["reply"]

    def store_snapshot(self, identity: str = "ctl"):
        """(grid as a rows x cols uint8 array, version vector) from the store, asked from h0."""
        import numpy as np

        p = self.child("h0", SNAPSHOT_CHILD, self.files[identity], self.run)
        data = json.loads(p.stdout.strip().splitlines()[-1]) if p.returncode == 0 and p.stdout.strip() else None
        if data is None:
            raise RuntimeError(f"no snapshot from the store: {p.stdout[-500:]} {p.stderr[-2000:]}")
        grid = np.frombuffer(base64.b64decode(data["cells"]), dtype=np.uint8).reshape(data["rows"], data["cols"])
        return grid, data["versions"]

    def compare_replicas(self, grid, versions: dict[str, int]) -> dict[str, ReplicaCheck]:
        """Every dumped replica against the store's ``grid`` and version vector."""
        import numpy as np

        from misc_mapstore.protocol import codec as wire
        from misc_mapstore.protocol.lattice import Snapshot

        out: dict[str, ReplicaCheck] = {}
        for r, path in self.dumps.items():
            if not path.exists():
                out[r] = ReplicaCheck(r, written=False)
                continue
            snap = wire.decode(path.read_bytes(), Snapshot)
            arr = snap.array()
            ndiff = int(np.count_nonzero(arr != grid)) if arr.shape == grid.shape else int(grid.size)
            behind = {w: v - snap.versions.get(w, 0) for w, v in versions.items() if v > snap.versions.get(w, 0)}
            ahead = {w: v - versions.get(w, 0) for w, v in snap.versions.items() if v > versions.get(w, 0)}
            out[r] = ReplicaCheck(r, True, ndiff, behind, ahead)
        return out

    def stop_all(self) -> None:
        for name in [n for n in self.procs if n.startswith("misc-agent")] + ["misc-world", "misc-mapstore"]:
            p = self.procs.get(name)
            if p is not None:
                self.net.stop(p)


def cutter(d: Deployment, c: Cut, log=print) -> threading.Thread:
    """A thread unplugging ``c.host`` ``c.at`` s after the run started, for ``c.duration`` s."""

    def go() -> None:
        started = d.wait_run_started(120.0)
        if started is None:
            return
        time.sleep(max(0.0, started + c.at - time.monotonic()))
        if d.procs["misc-world"].poll() is None:
            log(f"multihost: cut {c.host} for {c.duration:g} s")
            d.net.cut(c.host)
            time.sleep(c.duration)
            d.net.restore(c.host)
            log(f"multihost: restored {c.host}")

    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map", default="paper")
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--run", default="multihost")
    ap.add_argument("--security", choices=("none", "mtls", "userpass"), default="mtls")
    ap.add_argument("--cut", type=parse_cut, action="append", default=[], metavar="HOST@AT:FOR")
    ap.add_argument("--rejoin-grace", type=float, default=30.0, metavar="S",
                    help="seconds the world keeps a lost robot's body and slot (default 30)")
    ap.add_argument("--check-replicas", action="store_true",
                    help="compare every robot's final replica with the store's grid (exit 1 on a difference)")
    ap.add_argument("--report", type=Path, default=None, help="copy the world's report here")
    ap.add_argument("--logs", type=Path, default=None, help="keep the processes' logs here")
    ap.add_argument("--timeout", type=float, default=900.0, help="give up after this many seconds")
    ap.add_argument("--world-args", default="", help="extra misc-world run arguments (one string)")
    args = ap.parse_args(argv)
    if not 1 <= args.robots <= 200:
        ap.error("--robots must be 1..200")
    reason = netns.unavailable_reason()
    if reason is not None:
        print(f"multihost: cannot make network namespaces here: {reason}", file=sys.stderr)
        return 77
    robots = [str(i) for i in range(1, args.robots + 1)]
    hosts = ["h0", *(f"r{r}" for r in robots)]
    for c in args.cut:
        if c.host not in hosts:
            ap.error(f"--cut {c.host}: no such host (have {', '.join(hosts)})")
    work = Path(tempfile.mkdtemp(prefix="misc-multihost-"))
    status = 1
    with netns.topology(hosts) as net:
        d = Deployment.make(net, work, security=args.security, robots=robots, run=args.run, map_name=args.map,
                            logs=args.logs)
        print(f"multihost: hosts {', '.join(f'{h}={net.addr(h)}' for h in hosts)}; router {d.ep}; "
              f"security {args.security}; logs {d.logs}", flush=True)
        report = work / "report.json"
        d.start_store()
        d.start_world(report, rejoin_grace=args.rejoin_grace, extra=args.world_args.split())
        d.start_agents(dump=args.check_replicas)
        for c in args.cut:
            cutter(d, c, log=lambda s: print(s, flush=True))
        try:
            rc_world = d.wait_world(args.timeout)
            if rc_world is None:
                print(f"multihost: the world did not finish within {args.timeout:g} s", file=sys.stderr)
            status = 1 if rc_world is None else rc_world
            if args.check_replicas:
                exits = d.wait_agents(30.0)
                grid, versions = d.store_snapshot()
                for r, chk in d.compare_replicas(grid, versions).items():
                    print(f"multihost: robot {r} (exit {exits.get(r)}): {chk.describe()}", flush=True)
                    if not chk.consistent and status == 0:
                        status = 1
        except KeyboardInterrupt:
            status = 130
        finally:
            d.stop_all()
        if report.exists():
            rep = json.loads(report.read_text())
            turns = [f"{e['event']} {e['robot']}@{e['tick']}" for e in rep.get("events", [])
                     if e.get("event") in ("lost", "deadline", "rejoin")]
            print(f"multihost: complete={rep.get('complete')} covered={rep.get('covered_cells')}/"
                  f"{rep.get('coverable_cells')} makespan={rep.get('makespan_ticks')} "
                  f"repetition={rep.get('repetition_rate')}" + (f" ({', '.join(turns)})" if turns else ""),
                  flush=True)
            if args.report:
                shutil.copyfile(report, args.report)
        else:
            print(f"multihost: no report; see {d.logs}", file=sys.stderr)
    if args.logs is not None or status == 0:
        shutil.rmtree(work, ignore_errors=True)  # certificates, configs, store data (logs are in --logs)
    else:
        print(f"multihost: kept {work} for a look", file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
