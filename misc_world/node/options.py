"""The options of ``misc-world run``, read once from its parser (:func:`misc_world.node.cli.build_parser`,
where every default is defined) into a frozen :class:`WorldOptions`."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

from misc_mapstore.protocol.cells import Cell

# help texts misc-world run and misc-sim share
CLOCK_HELP = ("lockstep (default): each tick waits for every live robot's action; realtime: a tick every "
              "0.5 s / --rtf, each robot's latest action applied (robots act asynchronously)")
SEED_HELP = "recorded in the report (default 0; nothing in a run draws random numbers)"


@dataclass(frozen=True)
class WorldOptions:
    map: str
    run: str = "misc"
    engine: str = "physics"  # physics | grid
    clock: str = "lockstep"  # lockstep | realtime
    rtf: float = 1.0  # real-time factor of the realtime clock
    deadline: float = 2.0  # lockstep: seconds a robot has to act
    max_ticks: int | None = None  # None: metrics.default_max_ticks once the run starts
    robots: int = 0  # the run starts when this many robots joined (0: at the first)
    robot_diameter: float | None = None
    report: str | None = None
    starts: dict[str, Cell] = field(default_factory=dict)  # --start ID=ROW,COL
    seed: int = 0
    policy: str = "rejoin"  # recorded in the report
    linger: float = 2.0  # seconds the report queryable stays up after the run
    rejoin_grace: float = 0.0  # s a lost robot's body and slot wait for it to come back (0: fail at once)
    link_timeout: float = 120.0  # s our router link may stay down before the run is ended (0: for ever)
    mode: str = "peer"  # the Zenoh session's mode
    log_level: str = "INFO"

    @property
    def client_mode(self) -> bool:
        """Our session reaches the others through a router (whose link may go down)."""
        return self.mode == "client"


def options_from_args(args: argparse.Namespace) -> WorldOptions:
    """``misc-world run``'s parsed arguments as options.  The session mode: ``--mode``, else client with
    ``--connect``, router with only ``--listen``, peer with neither."""
    mode = args.mode or ("client" if args.connect else "router" if args.listen else "peer")
    return WorldOptions(
        map=args.map, run=args.run, engine=args.engine, clock=args.clock, rtf=args.rtf, deadline=args.deadline,
        max_ticks=args.max_ticks, robots=args.robots, robot_diameter=args.robot_diameter, report=args.report,
        starts={str(rid): (int(c[0]), int(c[1])) for rid, c in args.start}, seed=args.seed, policy=args.policy,
        linger=max(0.0, args.linger), rejoin_grace=max(0.0, args.rejoin_grace), mode=mode,
        log_level=args.log_level, link_timeout=args.link_timeout,
    )
