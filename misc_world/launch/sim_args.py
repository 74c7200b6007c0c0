"""Command-line arguments of ``misc-sim``, shared by the distributed path and the in-process grid path.

One parser, one Namespace: ``map, robots, seed, start (list of "ID=ROW,COL"), robot_diameter, kill (list
of "ID@TICK"), add (list of "ID@TICK[=ROW,COL]"), max_ticks, report, policy, engine, figure`` plus the
distributed options (``clock, rtf, deadline, listen, run, timeout, data_dir, viewer ...``).  Both paths
read kill/add events through :func:`parse_kill` and :func:`parse_add` (``misc_world.core.spec`` events);
``misc-sim`` then checks the whole run once (:func:`misc_world.core.spec.run_spec`).
"""

from __future__ import annotations

import argparse
import re

from misc_mapstore.cli_args import (
    OneLineParser,
    nonneg_float,
    outputs_error,
    positive_float,
    positive_int,
)
from misc_mapstore.protocol.cells import Cell
from misc_mapstore.protocol.lattice import valid_writer_id
from misc_world.core.spec import Add, Kill
from misc_world.node.options import CLOCK_HELP, SEED_HELP

_EVENT_RE = re.compile(r"^\s*([^@=\s]+)\s*@\s*(\d+)\s*(?:=\s*(-?\d+)\s*,\s*(-?\d+)\s*)?$")


def _parse_event(text: str, what: str, allow_cell: bool) -> tuple[str, int, Cell | None]:
    m = _EVENT_RE.match(text or "")
    form = "ID@TICK[=ROW,COL]" if allow_cell else "ID@TICK"
    if m is None:
        raise ValueError(f"bad --{what} {text!r}: expected {form}")
    robot, tick, r, c = m.group(1), int(m.group(2)), m.group(3), m.group(4)
    if not valid_writer_id(robot):
        raise ValueError(f"bad --{what} {text!r}: robot id must be letters, digits, '_', '.', '-'")
    if r is not None and not allow_cell:
        raise ValueError(f"bad --{what} {text!r}: expected {form} (a kill takes no cell)")
    cell = (int(r), int(c)) if r is not None else None
    if cell is not None and (cell[0] < 0 or cell[1] < 0):
        raise ValueError(f"bad --{what} {text!r}: negative cell")
    return robot, tick, cell


def parse_kill(text: str) -> Kill:
    """``"2@150"`` -> Kill("2", 150); ValueError with a clear message otherwise."""
    robot, tick, _ = _parse_event(text, "kill", allow_cell=False)
    return Kill(robot, tick)


def parse_add(text: str) -> Add:
    """``"4@100"`` or ``"4@100=3,7"`` -> Add("4", 100, (3, 7) | None)."""
    robot, tick, cell = _parse_event(text, "add", allow_cell=True)
    return Add(robot, tick, cell)


EXAMPLES = """examples:
  misc-sim --map paper --robots 3                       store + world + 3 robot processes
  misc-sim --map maze --robots 3 --kill 1@80            SIGKILL robot 1's process at tick 80
  misc-sim --engine grid --map gates --robots 4 --kill 2@60 --add 5@120 --report r.json
  misc-sim --map paper --robots 3 --clock realtime --rtf 8 --figure run.png
  misc-sim --map my_plan.json --robot-diameter 25 --start 1=0,0
exit status: 0 complete, 1 incomplete, 2 bad input"""


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="misc-sim",
        description="Run a whole MISC coverage system on this machine: store, world and one process per\n"
        "robot (default), or the in-process grid engine (--engine grid).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EXAMPLES,
    )
    p.add_argument("--map", required=True, help="map: a built-in name (paper, gates, ...; misc-world maps lists them), an ASCII .txt, a ROS .yaml or a geometric .json (README \"Maps\")")
    p.add_argument("--robots", type=int, default=3, metavar="K", help="number of robots at the start (default 3; 0: none, the run starts with an --add ID@0)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help=SEED_HELP)
    p.add_argument("--start", action="append", default=[], metavar="ID=ROW,COL",
                   help="start cell of a robot (repeatable); otherwise the map's marks, then free cells")
    p.add_argument("--robot-diameter", type=positive_float, default=None, metavar="D", help="the robot body's diameter in map units; cells are D / 0.9 (default 18: cells of 20; 0.18 m for ROS maps)")
    p.add_argument("--kill", action="append", default=[], metavar="ID@TICK",
                   help="SIGKILL robot ID's process when the run reaches TICK (repeatable; an added robot after its add's tick)")
    p.add_argument("--add", action="append", default=[], metavar="ID@TICK[=ROW,COL]",
                   help="start a new robot process at TICK (repeatable)")
    p.add_argument("--max-ticks", type=positive_int, default=None, metavar="N",
                   help="stop the run after N ticks (N >= 1; default: 10 x the lower bound + 4 x (rows + cols), "
                   "at least 20000; a run that stops on it says so)")
    p.add_argument("--report", default=None, metavar="FILE", help="write the misc-report/1 JSON here (a file already there is removed when the "
                   "distributed run starts: a run that ends without a report leaves none)")
    p.add_argument("--policy", choices=("rejoin", "paper"), default="rejoin",
                   help="rejoin (default): a robot with no planned cell at its GATE goes to the nearest remaining "
                   "work; paper: it stops there, as in the paper")
    p.add_argument("--engine", choices=("physics", "grid"), default="physics",
                   help="physics: pymunk world over Zenoh with one process per robot (default); "
                   "grid: the exact in-process engine")
    p.add_argument("--figure", default=None, metavar="FILE",
                   help="write a PNG (FILE ends in .png) of the finished run: cells by state, each robot's path, summary")
    # distributed system
    p.add_argument("--world-engine", choices=("physics", "grid"), default=None,
                   help="engine inside the world process (default: physics); --world-engine grid runs the "
                   "distributed system over the exact grid engine")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep", help=CLOCK_HELP)
    p.add_argument("--rtf", type=positive_float, default=1.0, metavar="X",
                   help="real-time factor of the realtime clock (default 1: a tick every 0.5 s)")
    p.add_argument("--deadline", type=positive_float, default=2.0, metavar="S", help="seconds a robot has to act (a lockstep tick; under the realtime clock, since its newest "
                   "observation, and its last action) before it is failed (default 2)")
    p.add_argument("--rejoin-grace", type=nonneg_float, default=0.0, metavar="S",
                   help="seconds a lost robot (token gone, deadline missed) may come back to its body "
                   "(default 0: lost is final; a --kill is always final)")
    p.add_argument("--listen", default=None, metavar="ENDPOINT",
                   help="endpoint of the store's router (default tcp/127.0.0.1:<free port>)")
    p.add_argument("--direct-links", action="store_true",
                   help="the world and the agents as Zenoh peers linked directly (the world listens on a "
                   "127.0.0.1 port of its own; each agent connects to it and to the store's router), so a "
                   "tick's observations, Tick and actions need not pass the router (default: every process a "
                   "client of the router, as robots started by hand are; README \"Benchmarks\": no faster tick)")
    p.add_argument("--run", default=None, help="run id (default: sim-<pid>)")
    p.add_argument("--data-dir", default=None, metavar="DIR",
                   help="the store's persistence directory, empty or new (default: a fresh one beside the "
                        "logs); a store that dies during the run is started again from it, at most 3 times")
    p.add_argument("--timeout", type=positive_float, default=600.0, metavar="S", help="wall-clock limit of the whole run, seconds (default 600; then every process is stopped and the "
                   "world's report so far written, marked interrupted and incomplete)")
    p.add_argument("--log-dir", default=None, metavar="DIR",
                   help="write each process's output to a file here (default: a new misc-sim-* directory in "
                        "the temporary directory, removed after a complete run, named at the start)")
    p.add_argument("--quiet", action="store_true", help="no summary table, no progress lines")
    p.add_argument("--progress-every", type=nonneg_float, default=5.0, metavar="S",
                   help="a progress line (tick, covered cells, live robots) every S seconds of wall time "
                        "(default 5; 0: none)")
    # Rerun (misc_mapstore.viz.options: no rerun import): misc-sim spawns / serves the viewer once and
    # gives every process (store, world, agents) --connect-viewer, --recording-id = the run id, and
    # --rrd FILE when FILE holds {process} (each its own file), else --rrd to the world only
    from misc_mapstore.viz.options import RUN_RRD_HELP, add_viewer_args

    add_viewer_args(p, rrd_help=RUN_RRD_HELP)
    # ROS 2 (misc_world.ros2): --ros2, --mcap FILE and the --ros-* options, passed on to misc-ros2
    from misc_world.ros2.launch import add_launch_args

    add_launch_args(p)
    return p


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse and validate; exits with status 2 and one clear line on bad input."""
    p = build_parser()
    args = p.parse_args(argv)
    try:
        args.kill_events = [parse_kill(k) for k in args.kill]
        args.add_events = [parse_add(a) for a in args.add]
    except ValueError as e:
        p.error(str(e))
    if args.robots < 0:
        p.error("--robots must be >= 0")
    if args.robots == 0 and not args.add_events:
        p.error("no robot: give --robots K (K >= 1) or at least one --add ID@TICK")
    seen: set[str] = set()
    for a in args.add_events:
        if a.robot in seen:
            p.error(f"robot {a.robot} is added twice (--add {a.robot}@...): one --add per robot id")
        seen.add(a.robot)
    for a in args.add_events:  # before the kill checks: '--kill 1@5 --add 1@6' said robot 1 joins at tick 6
        if a.robot.isdigit() and str(int(a.robot)) == a.robot and 1 <= int(a.robot) <= args.robots:
            new_id = next(str(i) for i in range(args.robots + 1, args.robots + len(seen) + 2) if str(i) not in seen)
            span = "robot 1" if args.robots == 1 else f"robots 1-{args.robots}"
            p.error(f"--add {a.robot}@{a.tick}: robot {a.robot} is already in the run (--robots {args.robots} "
                    f"starts {span}); an id is used once, a killed robot's too: add it as {new_id}")
    if args.robots == 0 and min(a.tick for a in args.add_events) > 0:
        first = min(args.add_events, key=lambda a: a.tick)
        p.error(f"--robots 0: the run starts with its first robot, so one --add must be at tick 0 "
                f"(the first is {first.robot}@{first.tick})")
    if args.figure and not args.figure.lower().endswith(".png"):
        p.error(f"--figure writes a PNG: give a file name ending in .png (got {args.figure})")
    why = outputs_error((("--report", args.report), ("--figure", args.figure), ("--rrd", getattr(args, "rrd", None)),
                         ("--mcap", getattr(args, "mcap", None))))
    if why is not None:  # said before the run, not in a traceback after it
        p.error(why)
    from misc_world.floorplan.starts import repeated_start

    if (why := repeated_start(args.start)) is not None:
        p.error(why)
    killed: dict[str, int] = {}
    for k in args.kill_events:
        if k.robot in killed:
            p.error(f"robot {k.robot} is killed twice (--kill {k.robot}@{killed[k.robot]} and "
                    f"--kill {k.robot}@{k.tick}): a kill is final, give one --kill per robot id")
        killed[k.robot] = k.tick
    added = {a.robot: a.tick for a in args.add_events}
    for k in args.kill_events:
        if k.robot in added and k.tick <= added[k.robot]:
            p.error(f"--kill {k.robot}@{k.tick}: robot {k.robot} joins at tick {added[k.robot]} (--add); "
                    "kill it at a later tick")
    if args.max_ticks is not None:  # before: such an add ran the clock to the limit, then 'never joined'
        for opt, ev in [*(("--add", a) for a in args.add_events), *(("--kill", k) for k in args.kill_events)]:
            if ev.tick >= args.max_ticks:
                p.error(f"{opt} {ev.robot}@{ev.tick}: the run stops at tick {args.max_ticks} at the latest "
                        "(--max-ticks): give an earlier tick or a larger --max-ticks")
    return args

