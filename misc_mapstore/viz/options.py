"""The parts of the Rerun adapter that do not import Rerun: the command-line options, the Throttle
and an agent's change buffer.

``misc_mapstore.viz.stream`` (which imports ``rerun``: about 0.6 s of CPU per process) re-exports these.  A
process parses its options with them and imports ``misc_mapstore.viz.stream`` only when one of them asks for
a sink (:func:`has_viewer_options`), so a run without a viewer never pays for Rerun; with one, the
import can run in a background thread while the process gets on with joining the run, the agent's
:class:`AgentChanges` keeping every change until the Rerun side (``viz.AgentView``) is there to send
it.  The options and entity paths are documented in ``misc_mapstore.viz.stream``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from misc_mapstore.cli_args import viewer_port

DEFAULT_BIND = "127.0.0.1"
PLAIN_RRD_PROCESS = "world"  # the one child that writes --rrd FILE when FILE has no {process}


RRD_HELP = "save the recording to FILE; '{process}' in FILE becomes the process name"
RUN_RRD_HELP = ("save the recording: FILE with '{process}' gives every process its own file (world, store, "
                "agent-<id>; e.g. run-{process}.rrd), all with the run id as recording id; FILE without it "
                "is written by the world alone (plan, map, robots, events, metrics); --engine grid: one file, "
                "'{process}' = grid")


def add_viewer_args(parser: argparse.ArgumentParser, *, rrd_help: str = RRD_HELP) -> argparse.ArgumentParser:
    """Add the Rerun options (see ``misc_mapstore.viz.stream``) to a parser; returns the parser."""
    g = parser.add_argument_group("Rerun viewer")
    g.add_argument("--viewer", action="store_true", help="spawn the native Rerun viewer")
    g.add_argument("--connect-viewer", metavar="URL", default=None,
                   help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    g.add_argument("--serve-viewer", metavar="PORT", type=viewer_port, default=None,
                   help="serve the web viewer on PORT and its gRPC proxy on PORT+1 (bound to --bind)")
    g.add_argument("--bind", metavar="ADDR", default=DEFAULT_BIND,
                   help="address --serve-viewer binds (default 127.0.0.1)")
    g.add_argument("--rrd", metavar="FILE", default=None,
                   help=rrd_help.replace("%", "%%"))
    g.add_argument("--recording-id", metavar="ID", default=None, help="Rerun recording id (default: run id)")
    return parser


def has_viewer_options(args: argparse.Namespace) -> bool:
    """Whether any Rerun option (--viewer, --connect-viewer, --serve-viewer, --rrd) was given."""
    return bool(getattr(args, "viewer", False) or getattr(args, "connect_viewer", None)
                or getattr(args, "serve_viewer", None) is not None or getattr(args, "rrd", None))


def viewer_argv(args: argparse.Namespace, process: str | None = None) -> list[str]:
    """The Rerun options of ``args`` as a command line to pass on to a child process.

    ``--viewer`` and ``--serve-viewer`` are not passed on (the parent spawns or serves once and the
    children connect): pass ``connect_url`` via ``--connect-viewer`` instead (``Viz.connect_url``).
    For one child of a run with its name, see :func:`child_viewer_argv`.
    """
    out: list[str] = []
    if getattr(args, "connect_viewer", None):
        out += ["--connect-viewer", args.connect_viewer]
    if getattr(args, "rrd", None):
        out += ["--rrd", args.rrd]
    if getattr(args, "recording_id", None):
        out += ["--recording-id", args.recording_id]
    return out


def child_viewer_argv(args: argparse.Namespace, process: str, *, connect_url: str | None = None,
                      recording_id: str | None = None) -> list[str]:
    """The Rerun options for the child ``process`` (``world``, ``store``, ``agent-<id>``) of a run:

    - ``--connect-viewer``: ``connect_url`` (the viewer the parent spawned or serves), else the
      parent's own ``--connect-viewer``; every child streams to the same viewer;
    - ``--rrd``: the parent's FILE when it holds ``{process}`` (each child writes its own file);
      a FILE without the placeholder goes to the world only (one writer per file);
    - ``--recording-id``: the parent's, else ``recording_id`` (the run id), so all share one recording.

    Empty when the parent was given no Rerun option (and no ``connect_url``).
    """
    out: list[str] = []
    url = connect_url or getattr(args, "connect_viewer", None)
    if url:
        out += ["--connect-viewer", url]
    rrd = getattr(args, "rrd", None)
    if rrd and ("{process}" in rrd or process == PLAIN_RRD_PROCESS):
        out += ["--rrd", rrd]
    if not out:
        return out
    rid = getattr(args, "recording_id", None) or recording_id
    if rid:
        out += ["--recording-id", rid]
    return out


def rrd_path(pattern: str, process: str) -> str:
    """The file a process writes for ``--rrd pattern``: ``{process}`` replaced, else as given."""
    return pattern.replace("{process}", process) if "{process}" in pattern else pattern


# --------------------------------------------------------------------------------------- throttle


@dataclass
class Throttle:
    """Decide when to log something costly (the map, the robots): ``should_log(tick)``.

    True on the first call, when ``force`` is set (log the final frame!), when ``every_ticks`` ticks
    have passed since the last True, or when ``min_interval_s`` of wall time has. With both limits
    None it is always True.  Use ``every_ticks`` alone for a recording that is the same every run.
    """

    min_interval_s: float | None = 0.2
    every_ticks: int | None = None
    clock: Callable[[], float] = time.monotonic
    _last_wall: float | None = field(default=None, init=False, repr=False)
    _last_tick: int | None = field(default=None, init=False, repr=False)

    def should_log(self, tick: int | None = None, *, force: bool = False) -> bool:
        now = self.clock()
        ok = force or self._last_wall is None or (self.min_interval_s is None and self.every_ticks is None)
        if not ok and self.every_ticks is not None and tick is not None and self._last_tick is not None:
            ok = tick - self._last_tick >= self.every_ticks
        if not ok and self.min_interval_s is not None:
            ok = now - self._last_wall >= self.min_interval_s
        if ok:
            self._last_wall = now
            self._last_tick = tick
        return ok


MapThrottle = Throttle


# --------------------------------------------------------------------------------------- agent


class AgentChanges:
    """What an agent's planner changed, tick by tick, kept until a sink sends it.

    :meth:`step` runs once per planned tick and only compares and appends (a microsecond or two): the
    phase, the GATE cells and the route goal when they changed, and the planner's events.  ``sink``
    (a ``misc_mapstore.viz.stream.AgentView``, set when Rerun is ready, possibly from another thread) is
    asked to ``flush()`` when ``throttle`` says so; it takes the rows with :meth:`take` and sends each
    at its own tick, so a throttled or late sink still records every change.  Rows are
    ``(tick, sim_time, value)`` (``log``: ``(tick, sim_time, text, level)``).
    """

    KINDS = ("phase", "log", "gates", "goal")

    def __init__(self, robot: str, *, throttle: Throttle | None = None) -> None:
        self.robot = str(robot)
        self.cell_size = 1.0
        self.sink: Any = None
        self.throttle = throttle if throttle is not None else Throttle(min_interval_s=0.25)
        self._phase: str | None = None
        self._gates: tuple | None = None
        self._goal: tuple | None | bool = False  # False: nothing recorded yet
        self.rows: dict[str, list[tuple]] = {k: [] for k in self.KINDS}

    def step(self, tick: int, sim_time: float | None, phase: str, gates: Sequence[Sequence[int]],
             goal: Sequence[int] | None, events: Iterable[str] = ()) -> None:
        """One planned tick: the planner's phase, GATE cells, route goal (None: no trip) and events."""
        st = float(sim_time) if sim_time is not None else 0.0
        rows = self.rows
        if phase != self._phase:
            self._phase = phase
            rows["phase"].append((tick, st, str(phase)))
        gates = tuple(tuple(g) for g in gates)
        if gates != self._gates:
            self._gates = gates
            rows["gates"].append((tick, st, gates))
        goal = tuple(goal) if goal is not None else None
        if goal != self._goal:
            self._goal = goal
            rows["goal"].append((tick, st, goal))
        for ev in events:
            rows["log"].append((tick, st, str(ev), "INFO"))
        sink = self.sink
        if sink is not None and self.throttle.should_log(tick):
            sink.flush()

    def note(self, tick: int, text: str, level: str = "INFO", sim_time: float | None = None) -> None:
        """A line of the agent's own log (its end, a rejoin, ...), sent with the next frame."""
        self.rows["log"].append((int(tick), float(sim_time or 0.0), str(text), str(level).upper()))

    def pending(self) -> bool:
        return any(self.rows.values())

    def take(self) -> dict[str, list[tuple]]:
        """The rows gathered since the last take (and forget them)."""
        rows, self.rows = self.rows, {k: [] for k in self.KINDS}
        return rows
