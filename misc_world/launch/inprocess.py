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

import numpy as np

from misc_agent.planner import Decision, Others, Planner, contacts_off_grid
from misc_mapstore.lifeline import stop_on_signals
from misc_mapstore.protocol.cells import STEPS, Cell, robot_order
from misc_mapstore.protocol.lattice import Grid
from misc_mapstore.protocol.messages import Action, Announce, Progress
from misc_mapstore.viz.options import has_viewer_options
from misc_world.core.metrics import (
    RunRecorder,
    ended_short_note,
    never_reached,
    physics_note,
    progress_text,
    unreachable_note,
)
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
    fast_forward: bool = True  # advance runs of common ticks at once (``FastForward``: the same run)


@dataclass
class RunResult:
    report: dict
    grid: Grid
    gates: dict[str, list[Cell]]
    phases: dict[str, str]
    fast_forward_ticks: int = 0  # of the run's ticks, those ``FastForward`` advanced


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
    the run ends after the tick under way, its report marked ``interrupted`` (never complete).

    ``on_tick(tick, core, grid, planners)`` is called after every tick, or, when it has an attribute
    ``skips_ticks`` set to True, after every tick or run of ticks advanced at once (``FastForward``:
    up to ``FF_MAX`` ticks; a hook that only reads the time or the recorder's figures needs no more).
    The run is the same either way; without such a hook, or with ``cfg.fast_forward`` False, every
    tick is stepped one by one."""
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
            occupied = set(engine.occupied().values())
            cell = a.cell if a.cell is not None else pick_add_cell(plan, occupied, rec.covered, core.live_cells())
            if cell in occupied or not plan.is_free(cell):
                rec.event(t, "add-refused", a.robot, reason=f"cell {list(cell)} blocked or occupied")
                continue
            join(a.robot, cell, False)
        core.next_add = min((at for at in adds if at > t), default=None)
        core.add_cells = tuple(a.cell for at, due_then in adds.items() if at > t for a in due_then
                               if a.cell is not None and a.robot not in core.slots)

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
    ff = None
    if cfg.fast_forward and type(engine) is GridWorld and (on_tick is None or getattr(on_tick, "skips_ticks", False)):
        ff = FastForward(core, engine, grid, planners, announces, max_ticks,
                         last_event=max((*kills, *adds), default=-1))
    while (ff is not None and ff()) or run_tick(core, due, decide, max_ticks=max_ticks, grace_ticks=cfg.grace_ticks):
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
                     {r: p.phase for r, p in planners.items()}, ff.ticks if ff is not None else 0)



_FORWARD = Action.FORWARD
FF_MAX = 64  # ticks at most that ``FastForward`` advances at once (each advance has a fixed cost)


class FastForward:
    """Several lockstep ticks at once, with the same outcome as stepping them one by one.

    While no robot has failed or ended and nothing is scheduled (no kill or add to come), the robots
    are far apart, and each one's next ticks are its planner's common tick (``Planner.fast_step``:
    no contact, no bump, no trip, the local rule finds a cell no one holds), each robot in turn is
    planned, written and moved for up to k ticks alone, and the world, the recorder and the
    announcements are brought to where k lockstep ticks leave them.  Exact because nothing of one
    robot reaches another in k ticks: a robot's tick reads the grid within two cells of it and the
    announcements within one, writes within one cell and moves one cell, so robots at a Chebyshev
    distance D >= 2k + 6 at the start never read what another wrote or announced in those ticks
    (the writes merge with max, in any order), and the grid engine moves each as if alone
    (``GridWorld.alone_step``).  A robot whose common tick ends early (a contact, a bump, a dead
    end, a held cell) shortens k for all: every robot's ticks are taken back (its planner's
    ``fast_fields`` and its grid writes, none of which another robot read) and planned again.
    No tick in which coverage could complete, ``max_ticks`` falls or an event is due is advanced
    this way; the tick-by-tick path does those.  ``tests/world/test_fast_forward.py`` checks whole
    runs against stepping every tick."""

    def __init__(self, core: WorldCore, engine: GridWorld, grid: Grid, planners: dict[str, Planner],
                 announces: dict[str, Announce], max_ticks: int, last_event: int) -> None:
        self.core, self.engine, self.grid = core, engine, grid
        self.planners, self.announces = planners, announces
        self.max_ticks = max_ticks
        self.last_event = last_event  # the last tick a kill or add is scheduled for
        self.retry_at = 0  # no attempt before this tick (after attempts that advanced nothing)
        self.backoff = 1
        self.first: str | None = None  # the robot that cut the last attempt short: planned first
        self.ticks = 0  # ticks advanced this way (for the benchmarks)

    def __call__(self) -> bool:
        """Advance a run of ticks if the rules above allow two or more; True when it did."""
        core = self.core
        t = core.tick
        if t < self.retry_at:
            return False
        k = self._budget(t)
        n = self._advance(t, k) if k >= 2 else 0
        if n == 0:
            self.retry_at = t + self.backoff
            self.backoff = min(2 * self.backoff, FF_MAX)
            return False
        self.backoff = 1
        self.ticks += n
        return True

    def _budget(self, t: int) -> int:
        """The most ticks the rules allow from tick ``t`` before planning (0: none)."""
        core, rec = self.core, self.core.recorder
        if t <= self.last_event or core.held or rec.makespan is not None:
            return 0
        live = core.live()
        if len(live) != len(core.slots):
            return 0  # a robot failed or ended: its body is in the others' view (``_Ctx``)
        k = min(FF_MAX, self.max_ticks - t, (rec.coverable_count - rec.covered_count - 1) // max(1, len(live)))
        if k < 2:
            return 0
        state = self.engine.state
        rows, cols = self.grid.rows, self.grid.cols
        cells = []
        for r in live:
            st = state(r)
            if st.bumped or (st.contacts and not contacts_off_grid(rows, cols, st.cell, st.heading, st.contacts)):
                return 0
            p = self.planners[r]
            if p.route or p.suspects or p.ended:
                return 0
            cells.append(st.cell)
        if len(cells) > 1:
            a = np.array(cells)
            d = np.abs(a[:, None, :] - a[None, :, :]).max(axis=2)
            np.fill_diagonal(d, 1 << 30)
            k = min(k, (int(d.min()) - 6) // 2)
        return k

    def _advance(self, t: int, k: int) -> int:
        """Plan, write and move each robot alone for up to ``k`` ticks from tick ``t``; commit the
        ticks all of them got to (0: none, everything taken back)."""
        core, engine, planners = self.core, self.engine, self.planners
        data = self.grid.data
        ix = Others(self.announces, frozenset()).index()
        while True:
            runs, undo, cut = self._plan_alone(t, k, data, ix)
            if cut is None:
                break
            # a robot's common ticks end before k: take back every robot's ticks (its planner's
            # ``fast_fields``, its writes: no other robot read them) and plan k ticks again, that
            # robot first (rare: the budget is what ends most runs of ticks)
            for r, before, _, _ in runs:
                planners[r].set_fast_fields(before)
            for j, v in reversed(undo):
                data[j] = v
            self.first = cut
            k = runs[-1][3]
            if k == 0:
                return 0
        rec = core.recorder
        events = []
        for r, _, log, _ in runs:
            dt = 0
            singles: list = []
            for d, after in log:
                if d is None:  # a run straight on: (cell, heading, ticks, target, phase)
                    if singles:
                        rec.record_alone(r, [x[0] for x in singles], [x[1] for x in singles])
                        singles = []
                    rec.record_line(r, after[0], after[1], after[2])
                    dt += after[2]
                    continue
                singles.append((d[0], after))
                if d[4]:
                    for n, ev in enumerate(d[4]):
                        events.append((t + dt, robot_order(r), n, r, ev))
                dt += 1
            if singles:
                rec.record_alone(r, [x[0] for x in singles], [x[1] for x in singles])
            d, after = log[-1]
            if d is None:
                cell0, h, m, target, phase = after
                dr, dc = STEPS[h]
                end = (cell0[0] + m * dr, cell0[1] + m * dc)
                engine.place(r, engine.alone_state(end, h, _FORWARD, True, engine.contacts(end, h)))
                a = planners[r].announce(Decision(_FORWARD, (), target, phase, False, ()))
            else:
                engine.place(r, engine.alone_state(after[0], after[1], d[0], after[2], after[3]))
                a = planners[r].announce(Decision(d[0], d[1], d[2], d[3], False, d[4]))
            self.announces[r] = a
            core.slots[r].announce = a
        for tick, _, _, r, ev in sorted(events):
            core._planner_event(r, ev, tick)
        core.tick = t + k
        rec.end_tick(core.tick)
        return k

    def _plan_alone(self, t: int, k: int, data: bytearray, ix):
        """Each live robot's next ``k`` common ticks, planned (its planner's state moves on), written
        to ``data`` and moved alone, until one's common ticks end sooner.  Returns the runs
        ``(robot, planner fields before, log, ticks)``, the log's entries ``(decision, after)`` for a
        tick (``fast_step``'s tuple; ``(cell, heading, moved, contacts)`` after it) or ``(None, (cell,
        heading, m, target, phase))`` for m ticks straight on from that cell (``Planner.fast_run``, as
        far as ``GridWorld.clear_ahead`` lets it), the grid's undo log ``(flat index or slice, state
        before)``, and the robot whose run was shorter than ``k`` (the last run; None: every run has
        ``k`` ticks)."""
        engine, planners = self.engine, self.planners
        rows, cols = self.grid.rows, self.grid.cols
        live = self.core.live()
        if self.first in live:  # the robot that ended the last attempt's runs: likely again
            live.remove(self.first)
            live.insert(0, self.first)
        alone = engine.alone_step
        clear = engine.clear_ahead
        runs, undo = [], []
        for r in live:
            p = planners[r]
            before = p.fast_fields()
            st = engine.state(r)
            cell, h = st.cell, st.heading
            log = []
            fast, fast_run = p.fast_step, p.fast_run
            dt = 0
            straight = True  # try a run straight on first (not right after one: its end is no such tick)
            while dt < k:
                if straight:
                    n = k - dt
                    c = clear(cell, h)
                    if c < n:
                        n = c
                    s = fast_run(t + dt, cell, h, data, ix, n) if n >= 2 else None
                    if s is not None:
                        m, target, phase, writes = s
                        for lo, stride, count, v in writes:
                            sl = slice(lo, lo + (count - 1) * stride + 1, stride)
                            old = data[sl]
                            new = old.translate(_RAISE[v])
                            if new != old:
                                undo.append((sl, old))
                                data[sl] = new
                        log.append((None, (cell, h, m, target, phase)))
                        dr, dc = STEPS[h]
                        cell = (cell[0] + m * dr, cell[1] + m * dc)
                        dt += m
                        straight = False
                        continue
                d = fast(t + dt, cell, h, data, ix)
                if d is None:
                    break
                for rr, cc, v in d[1]:
                    j = rr * cols + cc
                    if v > data[j]:
                        undo.append((j, data[j]))
                        data[j] = v
                cell, h, moved, contacts = after = alone(cell, h, d[0])
                log.append((d, after))
                dt += 1
                if (contacts and not contacts_off_grid(rows, cols, cell, h, contacts)) or (
                        not moved and d[0] == _FORWARD):
                    break  # a contact (but with the grid's edge) or a bump: the next tick is not a common one
                straight = d[0] == _FORWARD
            runs.append((r, before, log, dt))
            if dt < k:
                return runs, undo, r
        return runs, undo, None


# by a state v, the bytes.translate table of max(state, v) (a run's writes merged into the grid)
_RAISE = tuple(bytes(max(x, v) for x in range(256)) for v in range(4))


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


def print_summary(report: dict, file=None, plan: FloorPlan | None = None) -> None:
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
        if plan is not None and (note := unreachable_note(report, plan)):
            console.print(note)
        if plan is not None and (note := ended_short_note(report, plan)):
            console.print(note)
    note = still_working_note(report)
    if note:
        console.print(note)
    if note := physics_note(report.get("physics")):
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

    skips_ticks = True  # it prints figures of the recorder: ``run`` may advance several ticks between calls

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

    on_tick.skips_ticks = all(getattr(h, "skips_ticks", False) for h in hooks)  # (the viewer logs every tick)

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
        print_summary(report, plan=plan)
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


