"""``misc-world``: inspect floor plans (``show``, ``maps``) and run the world process (``run``).

``misc-world show MAP`` prints the rasterised grid (``#`` blocked, ``.`` free, start ids; ids of
two or more digits show as ``*``), then the grid size, cell size and the blocked, free and coverable
cell counts.  Bad input prints one line on stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from misc_mapstore.cli_args import (
    OneLineParser,
    count,
    endpoint,
    log_level,
    nonneg_float,
    positive_float,
    positive_int,
)
from misc_mapstore.lifeline import follow_parent
from misc_mapstore.viz.options import add_viewer_args
from misc_world.core.metrics import out_of_reach_note
from misc_world.floorplan import MapError, builtin_description, builtin_names, load, to_ascii
from misc_world.floorplan.groundtruth import coverable
from misc_world.floorplan.starts import parse_start, repeated_start, resolve_starts
from misc_world.node.options import CLOCK_HELP, SEED_HELP

EXIT_BAD_INPUT = 2


def show_text(spec: str, robot_diameter: float | None = None, robots: int | None = None,
              overrides: dict[str, tuple[int, int]] | None = None) -> str:
    """What ``misc-world show`` prints; raises MapError on bad input."""
    plan = load(spec, robot_diameter)
    overrides = overrides or {}
    if robots is None:
        marked = max((int(k) for k in plan.starts), default=0)
        robots = max(marked, max((int(k) for k in overrides), default=0), 1)
    starts = resolve_starts(plan, robots, overrides)
    n_coverable = int(coverable(plan, starts).sum())
    blocked = int(plan.blocked.sum())
    free = plan.rows * plan.cols - blocked
    lines = [to_ascii(plan, starts), ""]
    lines.append(f"map:        {plan.name} ({plan.source or spec})")
    lines.append(f"grid:       {plan.rows} rows x {plan.cols} cols")
    lines.append(f"cell size:  {plan.cell_size:g}  (robot diameter {plan.robot_diameter:g} + clearance "
                 f"{plan.cell_size - plan.robot_diameter:g})")
    lines.append(f"blocked:    {blocked}")
    lines.append(f"free:       {free}")
    lines.append(f"coverable:  {n_coverable}")
    if plan.edge_blocked:
        lines.append(f"edge-blocked pairs: {len(plan.edge_blocked)}")
    if plan.felt is not None:
        felt = sum(bin(int(b)).count("1") for b in plan.felt[~plan.blocked].tolist())
        lines.append(f"blocked moves: {len(plan.bump_travel)} ({felt} felt at rest, "
                     f"{len(plan.bump_travel) - felt} found by a bump, {len(plan.bump_proofs)} of them proving "
                     "the cell blocked)")
    lines.append("starts:     " + ", ".join(f"{k}={r},{c}" for k, (r, c) in starts.items())
                 + "  (row,col, 0-based)")
    lines.extend(f"note:       {note}" for note in plan.notes)
    if note := out_of_reach_note(free, n_coverable):
        lines.append(f"note:       {note}")
    return "\n".join(lines)


def _cmd_show(args: argparse.Namespace) -> int:
    overrides = dict(args.start or [])
    text = show_text(args.map, args.robot_diameter, args.robots, overrides)
    sys.stdout.write(text + "\n")
    return 0


def _cmd_maps(args: argparse.Namespace) -> int:
    for name in builtin_names():
        sys.stdout.write(f"{name:10s} {builtin_description(name)}\n")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    try:
        import misc_world.node.main as world
    except ModuleNotFoundError as exc:
        if exc.name != "misc_world.node.main":
            raise
        sys.stderr.write("misc-world: error: the world process (misc_world.node.main) is not installed\n")
        return EXIT_BAD_INPUT
    child = None
    if getattr(args, "mcap", None):  # the recorder beside the world (misc_world.ros2.launch)
        from misc_mapstore.cli_args import output_path_error
        from misc_world.ros2 import launch as ros2_launch

        # said now: misc-ros2 exited 2 at its start, and the world went on waiting for robots
        if (why := output_path_error(args.mcap)) is not None:
            sys.stderr.write(f"misc-world: error: cannot write --mcap {args.mcap}: {why}\n")
            return EXIT_BAD_INPUT

        try:
            child = ros2_launch.start_beside_world(args)
        except ValueError as e:
            sys.stderr.write(f"misc-world: error: {e}\n")
            return EXIT_BAD_INPUT
    try:
        rc = world.run_main(args)
    finally:
        if child is not None:
            child_rc = ros2_launch.stop_child(child)
    if child is not None and (why := ros2_launch.failure(child_rc, args)):
        sys.stderr.write(f"misc-world: {why}\n")
        return max(int(rc or 0), 1)
    return int(rc or 0)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="misc-world", description="MISC world: floor plans and simulation.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
               "  misc-world maps                                     the built-in scenarios\n"
               "  misc-world show paper                               a plan's grid and cell counts\n"
               "  misc-world show my_map.yaml --robot-diameter 0.225 --robots 4\n"
               "  misc-world run --map paper --robots 3 --connect tcp/127.0.0.1:7447 --run demo   "
               "(misc-world run --help)\n"
               "exit status: 0 ok (run: complete), 1 run incomplete, 2 bad input")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=OneLineParser)

    show = sub.add_parser("show", help="print a rasterised floor plan and its cell counts")
    show.add_argument("map", metavar="MAP", help="built-in name or file (.txt, .yaml, .json)")
    show.add_argument("--robot-diameter", type=positive_float, default=None, metavar="D",
                      help="the robot body's diameter in map units; cells are D / 0.9 (default 18: cells of 20; 0.18 m for ROS maps)")
    show.add_argument("--robots", type=count, default=None, metavar="K",
                      help="number of robots whose starts to show (default: the map's marks)")
    show.add_argument("--start", type=parse_start, action="append", metavar="ID=ROW,COL",
                      help="override a start cell (0-based row and column); repeatable")
    show.set_defaults(handler=_cmd_show)

    maps = sub.add_parser("maps", help="list the built-in scenarios")
    maps.set_defaults(handler=_cmd_maps)

    run = sub.add_parser(
        "run", help="run the world process (physics, clock, ground truth) over Zenoh",
        description="The world of one run: it waits for --robots K agents (misc-agent) to join over the\n"
                    "store's router (misc-mapstore), then simulates their bodies, runs the clock and writes\n"
                    "the report.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="example (README \"The parts, one per machine if you like\"):\n"
               "  misc-mapstore --listen tcp/127.0.0.1:7447 --run demo --map paper &\n"
               "  misc-world run --map paper --robots 3 --connect tcp/127.0.0.1:7447 --run demo --report r.json\n"
               "  for i in 1 2 3; do misc-agent --connect tcp/127.0.0.1:7447 --run demo --robot $i & done\n"
               "exit status: 0 complete, 1 incomplete (or no router to reach), 2 bad input")
    run.add_argument("--map", required=True, metavar="MAP", help="built-in name or file")
    run.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                     help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447; repeatable (default, with no "
                     "--listen or --zenoh-config either: tcp/127.0.0.1:7447)")
    run.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                     help="Zenoh endpoint to listen on; repeatable")
    run.add_argument("--run", default="misc", metavar="RUN_ID", help="run id in the key space (default misc)")
    run.add_argument("--robots", type=count, default=0, metavar="K", help="expected robot count (default 0)")
    run.add_argument("--robot-diameter", type=positive_float, default=None, metavar="D",
                     help="the robot body's diameter in map units; cells are D / 0.9 (default 18: cells of 20; 0.18 m for ROS maps)")
    run.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep", help=CLOCK_HELP)
    run.add_argument("--rtf", type=positive_float, default=1.0, metavar="X",
                     help="real-time factor of the realtime clock (default 1: a tick every 0.5 s)")
    run.add_argument("--deadline", type=positive_float, default=2.0, metavar="S",
                     help="seconds a robot has to act (a lockstep tick; under the realtime clock, since its newest "
                          "observation, and its last action) before it is failed (default 2)")
    run.add_argument("--max-ticks", type=positive_int, default=None, metavar="N",
                     help="stop the run after N ticks (N >= 1; default: 10 x the lower bound + 4 x (rows + cols) "
                     "of the robots that start, at least 20000)")
    run.add_argument("--report", default=None, metavar="FILE", help="write the run report (JSON) here")
    run.add_argument("--seed", type=int, default=0, metavar="N", help=SEED_HELP)
    run.add_argument("--engine", choices=("physics", "grid"), default="physics",
                     help="physics (default): pymunk bodies; grid: the exact grid engine (the same paths)")
    run.add_argument("--start", type=parse_start, action="append", default=[], metavar="ID=ROW,COL",
                     help="override a start cell (0-based row and column); repeatable")
    # Read by misc_world.node.options and misc_mapstore.zenoh_cfg.config_from_args (same names as
    # zenoh_cfg.add_zenoh_args, defined here so `show` does not import zenoh).
    run.add_argument("--mode", choices=("peer", "client", "router"), default=None,
                     help="zenoh session mode (default: client with --connect, router with only --listen)")
    run.add_argument("--zenoh-config", default=None, metavar="FILE", help="json5 zenoh config loaded first")
    # Rerun: --viewer, --connect-viewer, --serve-viewer, --bind, --rrd ('{process}' -> world),
    # --recording-id (default: the run id); misc_mapstore.viz.options does not import rerun
    add_viewer_args(run)
    run.add_argument("--policy", choices=("rejoin", "paper"), default="rejoin",
                     help="rejoin (default): a robot with no planned cell at its GATE goes to the nearest remaining work; "
                          "paper: it stops there, as in the paper (the agents' own --policy decides; recorded in "
                          "the report)")
    run.add_argument("--linger", type=nonneg_float, default=2.0, metavar="S",
                     help="seconds the report stays queryable after the run (default 2)")
    run.add_argument("--rejoin-grace", type=nonneg_float, default=0.0, metavar="S",
                     help="seconds a lost robot's body and slot wait for it to rejoin (default 0: lost is final)")
    run.add_argument("--connect-timeout", type=positive_float, default=20.0, metavar="S",
                     help="seconds to keep trying to reach the router before giving up (default 20)")
    run.add_argument("--link-timeout", type=nonneg_float, default=120.0, metavar="S",
                     help="seconds the router link may stay down during the run (the clock stops meanwhile) "
                          "before the world gives up: the run ends incomplete, status 1 (default 120, the "
                          "agents' --idle-timeout; 0: wait for ever)")
    run.add_argument("--log-level", type=log_level, default="INFO", metavar="LEVEL",
                     help="DEBUG, INFO (default), WARNING or ERROR")
    # --mcap FILE and --ros-*: a misc-ros2 recorder beside the world (misc_world.ros2.launch)
    from misc_world.ros2.launch import add_launch_args

    add_launch_args(run, ros2=False)
    run.set_defaults(handler=_cmd_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    follow_parent()  # started by misc-sim: end with it
    parser = build_parser()
    args = parser.parse_args(argv)
    if (why := repeated_start(getattr(args, "start", None) or [])) is not None:
        parser.error(why)
    try:
        return args.handler(args)
    except MapError as exc:
        sys.stderr.write(f"misc-world: error: {exc}\n")
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:  # Ctrl-C before the run's own handler (loading a large plan): no traceback
        sys.stderr.write("misc-world: interrupted\n")
        return 1


if __name__ == "__main__":
    sys.exit(main())
