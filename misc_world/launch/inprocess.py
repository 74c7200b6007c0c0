"""The in-process lockstep engine: K planners and one world in one process (tests, benchmarks).

Each tick every live robot's planner sees the map as it stood at the start of the tick, plus the
announcements the other robots made with their previous action (exactly what an agent process sees
over Zenoh in lockstep); all writes are merged after every robot has decided; then the engine moves
the bodies.  Deterministic: the same inputs give the same report.
"""

from __future__ import annotations

import contextlib
import gc
import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from misc_agent.planner import Others, Planner
from misc_mapstore.lifeline import stop_on_signals
from misc_mapstore.protocol.cells import Cell, robot_order
from misc_mapstore.protocol.lattice import Grid
from misc_mapstore.protocol.messages import Announce, Progress
from misc_mapstore.viz.options import has_viewer_options
from misc_world.core.metrics import RunRecorder, never_reached, progress_text
from misc_world.core.spec import Add, Kill, RunSpec
from misc_world.core.world import RobotAction, WorldCore, run_tick
from misc_world.engines.engine import Engine
from misc_world.engines.grid import GridWorld
from misc_world.floorplan.plan import FloorPlan


@dataclass
class RunConfig:
    plan: FloorPlan
    starts: dict[str, Cell]
    map_name: str = "map"
    policy: str = "rejoin"
    seed: int = 0
    kills: Sequence[Kill] = ()
    adds: Sequence[Add] = ()
    max_ticks: int | None = 100_000  # None: metrics.default_max_ticks for the map and the starting robots
    engine: str = "grid"
    planner_options: dict = field(default_factory=dict)
    grace_ticks: int | None = None  # ticks allowed after coverage completes for robots to end


@dataclass
class RunResult:
    report: dict
    grid: Grid
    gates: dict[str, list[Cell]]
    phases: dict[str, str]


# the cyclic garbage collector's first threshold during a run (allocations between collections of
# the youngest generation; CPython's default is 700): a tick allocates thousands of short-lived,
# acyclic objects (messages, decisions, cells), and with the default the collector ran over the
# run's growing long-lived data (paths, maps) often enough to take 5-8 % of a big run
GC_THRESHOLD = 50_000


@contextlib.contextmanager
def _collector_for_runs():
    """Collect less often while a run allocates per tick; the thresholds as they were afterwards."""
    old = gc.get_threshold()
    gc.set_threshold(max(old[0], GC_THRESHOLD), *old[1:])
    try:
        yield
    finally:
        gc.set_threshold(*old)


def run(cfg: RunConfig, *, engine: Engine | None = None,
        on_tick: Callable[[int, WorldCore, Grid, dict[str, Planner]], None] | None = None,
        stop: threading.Event | None = None) -> RunResult:
    """Run one whole coverage run in this process and return its report.  ``stop`` set (a signal):
    the run ends after the tick under way, its report marked ``interrupted`` (never complete)."""
    with _collector_for_runs():
        return _run(cfg, engine, on_tick, stop)


def _run(cfg: RunConfig, engine: Engine | None, on_tick, stop: threading.Event | None) -> RunResult:
    from misc_world.floorplan.starts import pick_add_cell, start_heading

    t0 = time.perf_counter()
    plan = cfg.plan
    if engine is None:
        engine = GridWorld(plan)
    rec = RunRecorder(plan, map_name=cfg.map_name, engine=cfg.engine, clock="lockstep", seed=cfg.seed,
                      policy=cfg.policy)
    core = WorldCore(plan, engine, rec)
    grid = Grid(plan.rows, plan.cols)
    planners: dict[str, Planner] = {}
    announces: dict[str, Announce] = {}

    def join(robot: str, cell: Cell, initial: bool) -> None:
        heading = start_heading(plan, cell)
        core.spawn(robot, cell, heading, initial=initial)
        planners[robot] = Planner(robot, plan.rows, plan.cols, start=cell, policy=cfg.policy,
                                  **cfg.planner_options)

    for robot, cell in sorted(cfg.starts.items(), key=lambda kv: robot_order(kv[0])):
        join(robot, cell, True)
    kills: dict[int, list[str]] = {}
    for k in cfg.kills:
        kills.setdefault(k.tick, []).append(k.robot)
    adds: dict[int, list[Add]] = {}
    for a in cfg.adds:
        adds.setdefault(a.tick, []).append(a)

    def due() -> None:
        t = core.tick
        for robot in kills.get(t, ()):
            core.fail(robot, "kill")
        for a in adds.get(t, ()):
            if a.robot in core.slots:
                rec.event(t, "add-refused", a.robot, reason="id already in the run")
                continue
            at = engine.occupied()
            occupied = set(at.values())
            live = [at[r] for r in core.live() if r in at]
            cell = a.cell if a.cell is not None else pick_add_cell(plan, occupied, rec.covered, live)
            if cell in occupied or not plan.is_free(cell):
                rec.event(t, "add-refused", a.robot, reason=f"cell {list(cell)} blocked or occupied")
                continue
            join(a.robot, cell, False)
        core.next_add = min((at for at in adds if at > t), default=None)

    def decide() -> dict[str, RobotAction]:
        """Every live robot plans on the map as it stood at the start of the tick; then the writes merge."""
        live = core.live()
        live_set = set(live)
        failed = frozenset(r for r in core.slots if r not in live_set)
        view = Others(announces, failed)  # indexed once for every planner of this tick
        observation = core.observation
        decisions = [(planners[r], r, planners[r].step(observation(r), grid, view, failed)) for r in live]
        actions = {}
        apply = grid.apply
        for p, robot, d in decisions:
            if d.writes:
                apply(d.writes)
            a = p.announce(d)
            announces[robot] = a
            actions[robot] = RobotAction(d.action, a, 0, d.fallback, d.events)
        return actions

    max_ticks = cfg.max_ticks if cfg.max_ticks is not None else rec.default_max_ticks()
    interrupted = False
    while run_tick(core, due, decide, max_ticks=max_ticks, grace_ticks=cfg.grace_ticks):
        if on_tick is not None:
            on_tick(core.tick, core, grid, planners)
        if stop is not None and stop.is_set():
            interrupted = True
            break
    for a in cfg.adds:  # an add whose tick the run never reached: said in the report, as the world does
        if a.robot not in core.slots and a.tick > core.tick:
            rec.event(core.tick, "add-never-joined", a.robot, reason=never_reached(a.tick, core.tick))
    report = rec.report(time.perf_counter() - t0, interrupted=interrupted)
    report["max_ticks"] = max_ticks
    report["stopped_at_max_ticks"] = core.tick >= max_ticks and not report["complete"]
    return RunResult(report, grid, {r: list(p.gates) for r, p in planners.items()},
                     {r: p.phase for r, p in planners.items()})



# -- the summary table ------------------------------------------------------------------------------


def summary_table(report: dict) -> str:
    """A plain-text summary of a report (per robot and totals)."""
    lines = []
    hdr = f"{'robot':>6} {'moves':>7} {'new':>6} {'turns':>6} {'bumps':>6} {'fallback':>8}  status"
    lines.append(hdr)
    lines.append("-" * len(hdr))
    for rid, r in report["robots"].items():
        lines.append(f"{rid:>6} {r['moves']:>7} {r['new_cells']:>6} {r['turns']:>6} {r['bumps']:>6} "
                     f"{r.get('fallback_moves', 0):>8}  {r['status']}")
    lines.append("-" * len(hdr))
    mk = report["makespan_ticks"]
    lb = report["lower_bound_moves"]
    ratio = f"{mk / lb:.2f}x" if mk and lb else "-"
    lines.append(
        f"map {report['map']} ({report['grid']['rows']}x{report['grid']['cols']}), engine {report['engine']}, "
        f"policy {report.get('policy', '-')}")
    lines.append(
        f"coverable {report['coverable_cells']}  covered {report['covered_cells']}  "
        f"walled off {report['walled_off_cells']}  complete {'yes' if report['complete'] else 'NO'}")
    lines.append(
        f"total moves {report['total_moves']}  repetition {_repetition(report)}  "
        f"makespan {mk if mk is not None else '-'} ticks  lower bound {lb} moves  ({ratio})")
    if not report["complete"]:
        lines.append(f"uncovered: {len(report['uncovered'])} cells, e.g. {report['uncovered'][:5]}")
    lines += never_joined_notes(report)
    return "\n".join(lines)


def _repetition(report: dict) -> str:
    """Both repetition figures: repeated moves / moves, and the paper's (moves - N) / N when complete."""
    paper = report.get("paper_repetition_rate")
    return (f"{report['repetition_rate'] * 100:.2f}% of moves (paper's (moves - N) / N: "
            + ("-, incomplete" if paper is None else f"{paper * 100:.2f}%") + ")")


def print_summary(report: dict, file=None) -> None:
    """Print the summary with rich when the output is a terminal, plain text otherwise."""
    file = file or sys.stdout
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:  # pragma: no cover
        print(summary_table(report), file=file)
        return
    console = Console(file=file, highlight=False, soft_wrap=True)
    table = Table(title=f"MISC run on {report['map']} ({report['engine']} engine)")
    for col in ("robot", "moves", "new cells", "turns", "bumps", "fallback", "status"):
        table.add_column(col, justify="right" if col != "status" else "left")
    for rid, r in report["robots"].items():
        table.add_row(rid, str(r["moves"]), str(r["new_cells"]), str(r["turns"]), str(r["bumps"]),
                      str(r.get("fallback_moves", 0)), r["status"])
    console.print(table)
    mk = report["makespan_ticks"]
    lb = report["lower_bound_moves"]
    console.print(
        f"coverable {report['coverable_cells']}  covered {report['covered_cells']}  walled off "
        f"{report['walled_off_cells']}  complete: {'yes' if report['complete'] else 'NO'}\n"
        f"total moves {report['total_moves']}  repetition {_repetition(report)}  "
        f"makespan {mk if mk is not None else '-'} ticks  lower bound {lb} moves"
        + (f"  (makespan / lower bound {mk / lb:.2f})" if mk and lb else ""))
    if not report["complete"]:
        console.print(f"uncovered cells: {len(report['uncovered'])}, first {report['uncovered'][:8]}")
    note = still_working_note(report)
    if note:
        console.print(note)
    for line in never_joined_notes(report):
        console.print(line)


def never_joined_notes(report: dict) -> list[str]:
    """One line per robot that was to be added but never joined (events ``add-never-joined``,
    ``add-refused``)."""
    what = {"add-never-joined": "never joined", "add-refused": "was not added"}
    return [f"robot {e['robot']} {what[e['event']]}: {e.get('reason', '')}" for e in report.get("events", ())
            if e.get("event") in what]


def still_working_note(report: dict) -> str:
    """One line when a complete run ended with robots still at work: they cannot know every cell is covered
    (cells planned beyond walls found by bumping are tried first), and the world ends a run a grace period
    after coverage completes."""
    working = [rid for rid, r in report["robots"].items() if r["status"] == "running"]
    mk = report.get("makespan_ticks")
    if not report.get("complete") or not working or mk is None or report.get("interrupted"):
        return ""
    who = f"robot {working[0]} was" if len(working) == 1 else f"robots {', '.join(working)} were"
    return (f"{who} still trying planned cells when the world ended the run at tick "
            f"{report['ticks']}, {report['ticks'] - mk} ticks after coverage completed (robots cannot know that "
            "every cell is covered)")


class _ProgressLines:
    """``misc-sim --engine grid``'s progress: a line every ``every`` seconds, as the distributed run
    prints (a 1000 x 1000 map takes minutes)."""

    def __init__(self, expected: int, every: float = 5.0) -> None:
        self.expected, self.every = expected, every
        self.next = time.monotonic() + every

    def __call__(self, tick, core, grid, planners) -> None:
        now = time.monotonic()
        if now < self.next:
            return
        self.next = now + self.every
        rec = core.recorder
        pr = Progress(tick, 0.0, rec.covered_count, rec.coverable_count, tuple(core.live()), tuple(core.failed()),
                      rec.total_moves)
        print(f"misc-sim: {progress_text(pr, self.expected)}", flush=True)


def status_of(report: dict) -> int:
    return 0 if report["complete"] else 1


def run_from_args(args, spec: RunSpec) -> int:
    """``misc-sim --engine grid ...``: run ``spec`` in this process, print, write the report (and figure)."""
    plan = spec.plan
    cfg = RunConfig(
        plan=plan, starts=dict(spec.starts), map_name=spec.map_name, policy=args.policy, seed=args.seed,
        kills=spec.kills, adds=spec.adds, max_ticks=args.max_ticks,
    )
    logger = None  # unless --viewer/--connect-viewer/--serve-viewer/--rrd: then rerun is imported (about 1.5 s)
    if has_viewer_options(args):
        from misc_world.viz.run import logger_from_args

        logger = logger_from_args(args, plan, args.map)
    every = getattr(args, "progress_every", 5.0)
    progress = None if args.quiet or every <= 0 else _ProgressLines(len(cfg.starts), every)
    hooks = [h for h in (logger, progress) if h is not None]

    def on_tick(tick, core, grid, planners) -> None:
        for h in hooks:
            h(tick, core, grid, planners)

    stop = threading.Event()
    old = stop_on_signals(stop)  # Ctrl-C / SIGTERM: the run ends after this tick, with its report so far
    try:
        res = run(cfg, on_tick=on_tick if hooks else None, stop=stop)
        if logger is not None:
            from misc_world.viz.run import hold_viewer

            logger.finish(res)
            hold_viewer(logger)
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        if logger is not None:
            logger.close()
    report = res.report
    if report.get("interrupted"):
        print(f"misc-sim: interrupted at tick {report.get('ticks', '?')}" +
              (f"; partial report (incomplete) in {args.report}" if args.report else ""), file=sys.stderr)
    if report.get("stopped_at_max_ticks"):
        from misc_world.core.metrics import max_ticks_line

        print(max_ticks_line("misc-sim", report, report["max_ticks"], args.max_ticks is None), file=sys.stderr)
    if not args.quiet:
        print_summary(report)
    if args.report:
        try:
            with open(args.report, "w") as f:
                json.dump(report, f, indent=1)
                f.write("\n")
        except OSError as e:
            print(f"misc-sim: cannot write --report {args.report}: {e.strerror or e}", file=sys.stderr)
            return 1
    if args.figure:
        try:
            from misc_world.viz.figure import render_figure

            render_figure(args.figure, plan, res.grid.array, report, res.gates)
        except Exception as e:  # the figure is a by-product: say so, keep the run's status
            print(f"misc-sim: could not write the figure: {e}", file=sys.stderr)
    return status_of(report)


