"""misc-bench micro: the small timed figures that tests used to assert (a shared, loaded machine made
those asserts fail; here they are printed, with the command and the machine's load, and written with
``--json``).  The tests keep the functional part of each (what is computed, what is noticed).

- ``mapgen``: generating and checking the 200 random maps of ``tests/world/test_mapgen.py`` (one
  connected region each, starts resolved, everything coverable from them);
- ``groundtruth``: ``coverable`` and ``reachable`` (one wall cell added) on a 1000 x 1000 open map
  (``tests/world/test_groundtruth.py``);
- ``decode``: decoding a small delta (3 cells), the hot path of every replica, best of 5 rounds
  (``tests/mapstore/test_codec.py``);
- ``lease``: a robot's Zenoh session (client, the agents' ``--lease-ms`` default) is frozen with SIGSTOP;
  the seconds until the router drops its liveliness token (the lease the world's failure detection
  rests on: ``tests/process/test_deploy_security.py``, ``test_distributed.py``, ``test_multihost.py``,
  ``test_netns.py`` assert that it is noticed, within their bounded waits).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence

from rich.console import Console
from rich.table import Table

from misc_world.bench.common import BenchError, Parser, command_line, header, show_table, write_json

PARTS = ("mapgen", "groundtruth", "decode", "lease")


def time_mapgen(seeds: int = 200) -> dict:
    """Seconds to generate and check ``seeds`` random maps (the test's loop, timed)."""
    from misc_world.floorplan.groundtruth import components, coverable
    from misc_world.floorplan.mapgen import random_map
    from misc_world.floorplan.starts import resolve_starts

    t0 = time.perf_counter()
    for seed in range(seeds):
        plan = random_map(seed)
        components(plan)
        coverable(plan, resolve_starts(plan, 3)).sum()
    wall = time.perf_counter() - t0
    return {"seeds": seeds, "wall_s": wall, "per_map_ms": 1e3 * wall / max(1, seeds)}


def time_groundtruth(size: int = 1000) -> dict:
    """Seconds for ``coverable`` and ``reachable`` (one extra wall) on a ``size`` x ``size`` open map."""
    from misc_world.floorplan.groundtruth import coverable, reachable
    from misc_world.floorplan.mapgen import open_map

    plan = open_map(size, size)
    t0 = time.perf_counter()
    cover = coverable(plan, [(0, 0)])
    t1 = time.perf_counter()
    walled = reachable(plan, [(0, 0)], extra_blocked={(5, 5)})
    t2 = time.perf_counter()
    return {"size": size, "cells": int(cover.sum()), "reachable": int(walled.sum()), "coverable_s": t1 - t0,
            "reachable_s": t2 - t1, "wall_s": t2 - t0}


def time_decode(n: int = 5000, rounds: int = 5) -> dict:
    """Microseconds to decode one small delta (3 cells, 100 x 100 grid): best and median of ``rounds``."""
    from misc_mapstore.protocol.codec import decode, encode
    from misc_mapstore.protocol.lattice import Delta

    raw = encode(Delta("robot-1", 12345, ((3, 4, 3), (3, 5, 1), (2, 4, 1))))
    per = []
    for _ in range(max(1, rounds)):
        t0 = time.perf_counter()
        for _ in range(n):
            decode(raw, Delta, rows=100, cols=100)
        per.append((time.perf_counter() - t0) / n)
    per.sort()
    return {"n": n, "rounds": len(per), "best_us": 1e6 * per[0], "median_us": 1e6 * per[len(per) // 2]}


# A frozen robot: its session (client of the router, the given lease) declares the token and waits.
_ROBOT = r"""
import sys, time
from misc_mapstore.zenoh_cfg import session_config
import zenoh
s = zenoh.open(session_config("client", connect=[sys.argv[1]], lease_ms=int(sys.argv[3])))
tok = s.liveliness().declare_token(sys.argv[2])
print("up", flush=True)
time.sleep(120)
"""


def time_lease(repeat: int = 3, lease_ms: int | None = None, timeout_s: float = 10.0) -> dict:
    """Seconds from SIGSTOP of a robot's session to the router dropping its liveliness token, ``repeat``
    times (a new robot process each time; the router is this process's own Zenoh session)."""
    import zenoh

    from misc_mapstore.zenoh_cfg import ROBOT_LEASE_MS, session_config
    from misc_world.launch.sim import free_port

    lease = ROBOT_LEASE_MS if lease_ms is None else lease_ms
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(session_config("router", listen=[ep]))
    seen: dict[str, tuple[float | None, float | None]] = {}

    def on_token(sample: zenoh.Sample) -> None:
        k = str(sample.key_expr)
        up, gone = seen.get(k, (None, None))
        seen[k] = (time.monotonic(), gone) if sample.kind == zenoh.SampleKind.PUT else (up, time.monotonic())

    sub = router.liveliness().declare_subscriber(f"misc-bench/lease/{os.getpid()}/*", on_token)
    noticed: list[float] = []
    missed = 0
    try:
        for i in range(max(1, repeat)):
            key = f"misc-bench/lease/{os.getpid()}/{i}"
            p = subprocess.Popen([sys.executable, "-c", _ROBOT, ep, key, str(lease)], stdout=subprocess.PIPE,
                                 stdin=subprocess.DEVNULL, text=True, start_new_session=True)
            try:
                assert p.stdout is not None
                if p.stdout.readline().strip() != "up":
                    raise BenchError(f"misc-bench micro lease: the robot process did not start (exit {p.poll()})")
                end = time.monotonic() + timeout_s
                while seen.get(key, (None, None))[0] is None and time.monotonic() < end:
                    time.sleep(0.01)
                os.kill(p.pid, signal.SIGSTOP)
                stopped = time.monotonic()
                while seen.get(key, (None, None))[1] is None and time.monotonic() < stopped + timeout_s:
                    time.sleep(0.005)
                gone = seen.get(key, (None, None))[1]
                if gone is None:
                    missed += 1
                else:
                    noticed.append(gone - stopped)
            finally:
                os.kill(p.pid, signal.SIGKILL)  # a stopped process takes SIGKILL at once
                p.wait(timeout=10)
    finally:
        sub.undeclare()
        router.close()
    noticed.sort()
    return {"lease_ms": lease, "repeat": max(1, repeat), "missed": missed,
            "noticed_s": [round(x, 3) for x in noticed],
            "min_s": noticed[0] if noticed else None, "median_s": noticed[len(noticed) // 2] if noticed else None,
            "max_s": noticed[-1] if noticed else None}


def _parser() -> Parser:
    ap = Parser(prog="misc-bench micro", description="The small timed figures the tests used to assert: random "
                "maps, the ground truth of a big open map, decoding a small delta, and how soon a frozen "
                "robot's liveliness token goes (its lease).")
    ap.add_argument("--only", default=",".join(PARTS), help=f"comma-separated parts (default {','.join(PARTS)})")
    ap.add_argument("--seeds", type=int, default=200, help="random maps for mapgen (default 200)")
    ap.add_argument("--size", type=int, default=1000, help="side of the open map for groundtruth (default 1000)")
    ap.add_argument("--decodes", type=int, default=5000, help="decodes per round (default 5000)")
    ap.add_argument("--repeat", type=int, default=3, help="frozen robots for lease (default 3)")
    ap.add_argument("--json", metavar="FILE", help="also write every figure as JSON")
    return ap


def _fmt(x: float | None, unit: str, digits: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f} {unit}"


def cmd_micro(rest: Sequence[str], console: Console) -> int:
    args = _parser().parse_args(list(rest))
    parts = [p.strip() for p in args.only.split(",") if p.strip()]
    bad = [p for p in parts if p not in PARTS]
    if bad or not parts:
        raise BenchError(f"--only: unknown part {', '.join(bad) or args.only!r} (use {', '.join(PARTS)})")
    for name in ("seeds", "size", "decodes", "repeat"):
        if getattr(args, name) < 1:
            raise BenchError(f"--{name} must be at least 1")
    command = command_line("micro", rest)
    prov = header(console, command)
    out: dict = {"command": command, "provenance": prov}
    t = Table(title="Small timed figures (what tests used to assert; a loaded machine stretches them)")
    for c in ("what", "figure", "detail"):
        t.add_column(c, justify="left" if c != "figure" else "right")
    if "mapgen" in parts:
        r = out["mapgen"] = time_mapgen(args.seeds)
        t.add_row(f"{r['seeds']} random maps generated and checked", _fmt(r["wall_s"], "s"),
                  f"{r['per_map_ms']:.1f} ms a map (the test's former bound: 20 s for 200)")
    if "groundtruth" in parts:
        r = out["groundtruth"] = time_groundtruth(args.size)
        t.add_row(f"ground truth of a {r['size']} x {r['size']} open map", _fmt(r["wall_s"], "s"),
                  f"coverable {r['coverable_s']:.2f} s + reachable {r['reachable_s']:.2f} s, {r['cells']:,} cells "
                  "(former bound: 2 s)")
    if "decode" in parts:
        r = out["decode"] = time_decode(args.decodes)
        t.add_row("decode of a small delta (3 cells)", _fmt(r["best_us"], "us", 1),
                  f"best of {r['rounds']} rounds of {r['n']}; median {r['median_us']:.1f} us (former bound: 100 us)")
    if "lease" in parts:
        r = out["lease"] = time_lease(args.repeat)
        t.add_row(f"frozen robot's token dropped (lease {r['lease_ms']} ms)", _fmt(r["median_s"], "s"),
                  f"median of {r['repeat']}: min {_fmt(r['min_s'], 's')}, max {_fmt(r['max_s'], 's')}"
                  + (f", {r['missed']} never noticed" if r["missed"] else "") + " (former bounds: 0.5 to 2.5 s)")
    show_table(console, t, command, f"load {' '.join(map(str, prov.get('load', [])))}")
    write_json(args.json, out)
    return 0
