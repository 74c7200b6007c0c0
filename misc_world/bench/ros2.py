"""``misc-bench ros2``: what the ROS 2 view (``misc_world.ros2``) costs a distributed run (``--json``).

The same ``misc-sim`` run (map, robots, seed, the physics world by default) is timed with no ROS 2
view, with ``--ros2`` (misc-ros2 publishing on rmw_zenoh keys), with ``--mcap FILE`` and with both;
the modes are interleaved (each round in a rotated order), ``--repeat`` runs each (one warm-up round
first, not counted).  Two times
per run:

- ``run``: the world's own wall time of the run (the report's ``wall_time_s``: first tick to the
  end), which is what the view could slow down (it shares the machine's cores; nothing in the run
  waits for it);
- ``command``: the whole misc-sim command (it also starts misc-ros2, waits until it listens before
  the robots start, and waits at the end for its final frame and the MCAP file).

Printed: per mode the median of each, the ratio of the medians to the mode without the view, and the
median of the per-round ratios (each round's runs are back to back); the CPU seconds of the whole
command (every process, from ``RUSAGE_CHILDREN``) and misc-ros2's own CPU seconds while the run went
on (from its log), which do not depend on how loaded the machine is as much as wall times do.  The
target is a ratio of the run time of at most 1.10.
"""

from __future__ import annotations

import json
import re
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MODES = {"off": [], "ros2": ["--ros2"], "mcap": ["--mcap", "{mcap}"], "ros2+mcap": ["--ros2", "--mcap", "{mcap}"]}
TARGET = 1.10


_VIEW_CPU = re.compile(r"CPU ([0-9.]+) s to get ready, ([0-9.]+) s while the run went on, ([0-9.]+) s for the final")


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def one_run(base: list[str], extra: list[str], tmp: Path, tag: str) -> tuple[float, float, float, float | None]:
    """(run s, command s, CPU s of every process of the command, misc-ros2's CPU s during the run)."""
    report = tmp / f"{tag}.json"
    mcap = tmp / f"{tag}.mcap"
    logs = tmp / f"{tag}-logs"
    cmd = [sys.executable, "-m", "misc_world.launch.sim", *base, "--quiet", "--report", str(report),
           "--log-dir", str(logs), *[a.replace("{mcap}", str(mcap)) for a in extra]]
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    p = subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                       text=True, timeout=900)
    wall = time.perf_counter() - t0
    cpu = _children_cpu() - cpu0  # misc-sim and every process it started (all waited for)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {p.returncode}: {p.stderr[-500:]}")
    rep = json.loads(report.read_text())
    view = None
    log = logs / "ros2.log"
    if log.exists() and (m := _VIEW_CPU.search(log.read_text(errors="replace"))):
        view = float(m.group(2))
    return float(rep["wall_time_s"]), wall, cpu, view


def main(argv: list[str] | None = None, prog: str = "misc-bench ros2") -> int:
    from misc_mapstore.cli_args import positive_int
    from misc_world.bench.common import Parser  # its errors: one line, status 2 (misc-bench's main)
    from misc_world.floorplan import load

    ap = Parser(prog=prog, description="What the ROS 2 view costs a distributed misc-sim run.")
    ap.add_argument("--map", default="paper", help="map of the runs (default paper)")
    ap.add_argument("--robots", type=positive_int, default=3, metavar="K", help="robots of each run (default 3)")
    ap.add_argument("--repeat", type=positive_int, default=3, metavar="N",
                    help="rounds, each running every mode once in a rotated order, after a warm-up round that "
                    "is not counted; medians are printed (default 3)")
    ap.add_argument("--modes", default=",".join(MODES),
                    help=f"comma-separated, of {', '.join(MODES)}; off among them (default {','.join(MODES)})")
    ap.add_argument("--sim-args", default="", help="more misc-sim options, e.g. '--world-engine grid'")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)
    modes = [m for m in args.modes.split(",") if m]
    bad = [m for m in modes if m not in MODES]
    if bad or "off" not in modes or args.repeat < 1:
        ap.error(f"--modes must include off and be among {', '.join(MODES)}; --repeat >= 1")
    load(args.map)  # a bad map: its one line now (MapError), not misc-sim's stderr in a traceback
    base = ["--map", args.map, "--robots", str(args.robots), *shlex.split(args.sim_args)]
    times: dict[str, list[tuple]] = {m: [] for m in modes}
    with tempfile.TemporaryDirectory(prefix="misc-ros2-bench-") as d:
        tmp = Path(d)
        for rnd in range(args.repeat + 1):
            k = rnd % len(modes)  # each round starts with another mode: no mode always runs first
            for m in modes[k:] + modes[:k]:
                t = one_run(base, MODES[m], tmp, f"{m}-{rnd}")
                if rnd > 0:
                    times[m].append(t)
    out = {"command": f"{prog} " + " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv)),
           "map": args.map, "robots": args.robots, "repeat": args.repeat, "modes": {}}
    off = times["off"]
    for m in modes:
        run_t = [t[0] for t in times[m]]
        cmd_t = [t[1] for t in times[m]]
        out["modes"][m] = {
            "run_s": round(statistics.median(run_t), 3), "command_s": round(statistics.median(cmd_t), 3),
            "run_ratio": round(statistics.median(run_t) / statistics.median([t[0] for t in off]), 3),
            "command_ratio": round(statistics.median(cmd_t) / statistics.median([t[1] for t in off]), 3),
            "run_ratio_paired": round(statistics.median(a[0] / b[0] for a, b in zip(times[m], off, strict=True)), 3),
            "cpu_s": round(statistics.median(t[2] for t in times[m]), 3),
            "view_cpu_in_run_s": (round(statistics.median(t[3] for t in times[m]), 3)
                                  if all(t[3] is not None for t in times[m]) else None),
            "runs": [[round(t[0], 3), round(t[1], 3), round(t[2], 3), t[3]] for t in times[m]],
        }
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(out["command"])
    print(f"misc-sim --map {args.map} --robots {args.robots} {args.sim_args}".rstrip() +
          f": median of {args.repeat} interleaved runs per mode (target: run ratio <= {TARGET:.2f})")
    print(f"{'mode':10s} {'run s':>7s} {'ratio':>6s} {'paired':>7s} {'command s':>10s} {'ratio':>6s} "
          f"{'CPU s':>7s} {'view CPU in run s':>18s}")
    for m, f in out["modes"].items():
        v = "-" if f["view_cpu_in_run_s"] is None else f"{f['view_cpu_in_run_s']:.2f}"
        print(f"{m:10s} {f['run_s']:7.2f} {f['run_ratio']:6.2f} {f['run_ratio_paired']:7.2f} "
              f"{f['command_s']:10.2f} {f['command_ratio']:6.2f} {f['cpu_s']:7.2f} {v:>18s}")
    return 0


if __name__ == "__main__":
    sys.exit(main(prog="python -m misc_world.bench.ros2"))
