"""Run metrics from ground truth, and the run report (schema ``misc-report/1``).

Repetition, two figures (both never below 0):

- ``repetition_rate`` = repeated moves / moves made, where a repeated move is a cell-to-cell step into
  a cell some robot had covered already.  Meaningful at every tick and at the end of any run (0 before
  the first move); this is what the live plot shows.
- ``paper_repetition_rate`` = (moves - N) / N with N the coverable cells less the walled-off ones, the paper's figure
  ((493 + 230 + 456 - 1117) / 1117 = 5.55%).  It only means something for a complete run, so it is
  ``None`` otherwise (a short run has fewer moves than cells: the formula would go negative); on a
  complete run it is at least -k / N (k robots start on k cells) and is reported as max(0, ...).

The recorder is pure bookkeeping: the engine loop tells it what each robot did each tick; it knows
the coverable cells from the floor plan and computes coverage, repetition, makespan, walled-off
cells and the report.  It never sees the shared map.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from itertools import repeat

import numpy as np

from misc_mapstore.protocol.cells import STEPS, Cell, robot_order
from misc_mapstore.protocol.messages import Action, Status
from misc_world.floorplan.plan import FloorPlan

REPORT_SCHEMA = "misc-report/1"
MIN_MAX_TICKS = 20_000
_FORWARD, _LEFT, _RIGHT, _WAIT = Action.FORWARD, Action.LEFT, Action.RIGHT, Action.WAIT


def report_of(data: bytes, *, final_only: bool = False) -> dict | None:
    """The ``misc-report/1`` dict in a payload (a file's bytes, a put or an answer on ``misc/R/report``),
    or None: not JSON, not a dict, another schema.  ``final_only``: only the run's result (``final``
    true or absent); a report "so far", answered by the world during the run, is None then."""
    try:
        rep = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    if not isinstance(rep, dict) or rep.get("schema") != REPORT_SCHEMA:
        return None
    return rep if not final_only or is_final(rep) else None


def is_final(report: dict) -> bool:
    """The run's result, not a report so far (``final`` false: the world's answer to a get during the run)."""
    return report.get("final", True) is True


def default_max_ticks(coverable: int, robots: int, rows: int, cols: int) -> int:
    """The tick limit of a run when none is given: generous for the map and the robots, ten times the
    lower bound ``ceil((N - k) / k)`` plus twice the map's perimeter in cells (turns, waits, trips
    round obstacles, robots that fail), never below 20,000 ticks."""
    k = max(1, robots)
    lb = max(0, math.ceil((coverable - k) / k))
    return max(MIN_MAX_TICKS, 10 * lb + 4 * (rows + cols))


def progress_text(pr, expected: int) -> str:
    """misc-sim's progress line; before the lockstep clock starts (tick 0, fewer robots in than
    started) it says the run waits for them, not that the missing robots are gone."""
    live = ",".join(pr.live) or "-"
    if pr.tick == 0 and len(pr.live) < expected and not pr.finished:
        return f"waiting for robots to join: {len(pr.live)} of {expected} in (live {live})"
    return f"tick {pr.tick}  covered {pr.covered}/{pr.coverable}  live {live}"


PACE_WINDOW_S = 10.0  # a realtime run's pace is judged over at least this much wall time
PACE_SHORT = 0.8  # slower than this share of the asked tick rate: said once


def pace_line(prog: str, ticks: int, seconds: float, rtf: float, tick_seconds: float) -> str | None:
    """One line when a realtime clock runs slower than asked (``ticks`` in ``seconds`` of wall time
    against ``rtf / tick_seconds`` a second), None while it keeps up to ``PACE_SHORT`` of that or there is
    too little to judge: the clock steps as fast as it can and says nothing, so a user who asked for more
    saw only a slower run."""
    if seconds < PACE_WINDOW_S or ticks <= 0 or rtf <= 0:
        return None
    asked, got = rtf / tick_seconds, ticks / seconds
    if got >= PACE_SHORT * asked:
        return None
    return (f"{prog}: the realtime clock runs at {got:,.0f} ticks/s, below the {asked:,.0f} asked (--rtf {rtf:g}): "
            "this machine cannot keep up (or the run paused); the run goes on at that pace")


def max_ticks_line(prog: str | None, report: dict, limit: int, derived: bool) -> str:
    """One line saying a run stopped on its tick limit before coverage was complete (``prog``: its
    program's prefix; None in a log line, which names its process already)."""
    how = "the default for this map and robots" if derived else "--max-ticks"
    return (f"{prog + ': ' if prog else ''}the run stopped at the tick limit {limit:,} ({how}) with {report['covered_cells']:,} of "
            f"{report['coverable_cells']:,} cells covered; give a larger --max-ticks to let it go on")


def coverable_mask(plan: FloorPlan, sources: list[Cell], blocked: set[Cell] | None = None) -> np.ndarray:
    """Free cells 4-connected (by drivable moves) to any source, not passing ``blocked`` cells
    (``misc_world.floorplan.groundtruth.reachable``: row runs and a union-find, milliseconds on 1000 x 1000)."""
    from misc_world.floorplan.groundtruth import reachable

    return reachable(plan, sources, blocked or ())


def out_of_reach_note(free: int, coverable: int) -> str:
    """One line when some of the plan's ``free`` cells lie where no robot can drive from the starts (the
    ``coverable`` ones are those it can): they are not coverable, the run is complete without them, which
    before nothing said (a room behind a door narrower than the robot dropped out of ``coverable`` in
    silence); '' when every free cell is coverable.  A door wider than the robot may still pass no cell:
    cells are a fixed grid (a ROS map's from its image's top-left pixel), so a door under two cells wide
    passes one only where a row or column of cells lines up with it (the note says so: QA found a 0.2 m
    door for a 0.18 m robot, 2 px off its cells, called narrower than the robot)."""
    n = free - coverable
    if n <= 0:
        return ""
    return (f"{n:,} of the {free:,} free cells lie where no robot can drive from its start, so they are not "
            "coverable (a closed room, or a door narrower than the robot, or narrower than two cells and not lined "
            "up with them; --start ID=ROW,COL puts a robot there)")


def unreachable_note(report: dict, plan: FloorPlan) -> str:
    """One line for an incomplete run whose uncovered cells lie where no surviving robot can drive (the
    robots of their region failed): such a run is incomplete by definition (README, "Running and faults"),
    and the summary said only "complete: NO" and the first cells, which read as the planner's fault."""
    uncovered = report.get("uncovered") or []
    if report.get("complete") or not uncovered:
        return ""
    live = [tuple(r["path"][-1]) for r in report.get("robots", {}).values() if r.get("status") != "failed" and r.get("path")]
    reach = coverable_mask(plan, live) if live else np.zeros((plan.rows, plan.cols), dtype=bool)
    n = sum(1 for r, c in uncovered if not reach[r, c])
    if n == 0:
        return ""
    which = f"all {n} lie" if n == len(uncovered) else (f"{n} of them lie" if n > 1 else "1 of them lies")
    return (f"{which} where no surviving robot can drive: the robots that could reach them failed (a region is "
            "covered only while one of its robots survives)")


def ended_short_note(report: dict, plan: FloorPlan) -> str:
    """One line for an incomplete run whose uncovered cells a robot that ended (done, or stopped at its
    GATE) can drive to, while no robot is still at work and the run was not stopped early: the planner
    ended short of complete coverage, which the algorithm promises while one robot survives.  Before,
    such a run said only "complete: NO" and the first cells (QA session 14 found two such defects)."""
    uncovered = report.get("uncovered") or []
    robots = report.get("robots", {})
    if report.get("complete") or not uncovered or report.get("interrupted"):
        return ""
    if any(r.get("status") == Status.RUNNING.value for r in robots.values()):
        return ""  # stopped at the tick limit or a timeout while robots worked: said by its own line
    ended = {rid: r for rid, r in robots.items()
             if r.get("status") in (Status.DONE.value, Status.STOPPED.value) and r.get("path")}
    if not ended:
        return ""
    reach = coverable_mask(plan, [tuple(r["path"][-1]) for r in ended.values()])
    n = sum(1 for r, c in uncovered if reach[r, c])
    if n == 0:
        return ""
    who = ", ".join(f"{rid} ({r['status']})" for rid, r in ended.items())
    cells = f"{n} uncovered cell{'s' if n > 1 else ''}"
    return (f"{cells} can be reached by robots that ended ({who}): they ended short of complete coverage, "
            "a planner defect: please report it with the map and the command")


def physics_note(figures: dict | None) -> str:
    """One line for a report whose physics jammed a move or left bodies unsettled (its ``physics``
    field, :meth:`PhysicsStats.figures`): the run may then differ from ``--engine grid``'s; '' otherwise
    (before, nothing said so)."""
    if not figures or not (figures.get("jams") or figures.get("unsettled_ticks")):
        return ""
    parts = []
    if figures.get("jams"):
        parts.append(f"{figures['jams']} move(s) jammed (not finished within the step budget: taken as bumps)")
    if figures.get("unsettled_ticks"):
        who = ", ".join(figures.get("unsettled_robots") or [])
        parts.append(f"{figures['unsettled_ticks']} tick(s) whose bodies did not settle"
                     + (f" (robots {who}: put back on their cells)" if who else ""))
    return "physics: " + "; ".join(parts) + ": this run may differ from --engine grid's"


@dataclass
class RobotRecord:
    start: Cell
    moves: int = 0
    new_cells: int = 0
    turns: int = 0
    waits: int = 0
    bumps: int = 0
    fallback_moves: int = 0
    status: str = Status.RUNNING.value
    path: list[Cell] = field(default_factory=list)
    joined_tick: int = 0
    ended_tick: int | None = None


class RunRecorder:
    """Ground-truth bookkeeping of one run."""

    def __init__(self, plan: FloorPlan, *, map_name: str, engine: str, clock: str, seed: int,
                 policy: str = "rejoin") -> None:
        self.plan = plan
        self.map_name = map_name
        self.engine = engine
        self.clock = clock
        self.seed = seed
        self.policy = policy
        self.robots: dict[str, RobotRecord] = {}
        # ``covered`` and ``_coverable`` are numpy views of flat bytearrays (0/1) that ``record`` reads and
        # writes by flat index: the same memory, without numpy's per-element cost on the hot path
        self._cols = plan.cols
        self._covered_flat = bytearray(plan.rows * plan.cols)
        self._coverable_flat = bytearray(plan.rows * plan.cols)
        self.covered = np.frombuffer(self._covered_flat, dtype=bool).reshape(plan.rows, plan.cols)
        self._coverable = np.frombuffer(self._coverable_flat, dtype=bool).reshape(plan.rows, plan.cols)
        self.coverable_count = 0
        self.covered_count = 0  # covered cells that are coverable
        self.events: list[dict] = []
        self.makespan: int | None = None
        self.initial_robots = 0
        self.tick = 0
        self.repeated_moves = 0  # moves into a cell that was covered already
        self._walled = np.zeros((plan.rows, plan.cols), dtype=bool)
        self._walled_count = 0
        self._failed_cells: dict[str, Cell] = {}

    # -- membership ----------------------------------------------------------------------------

    def add_robot(self, robot: str, start: Cell, tick: int, *, initial: bool) -> None:
        self.robots[robot] = RobotRecord(start=start, path=[start], joined_tick=tick)
        if initial:
            self.initial_robots += 1
        if not self._coverable[start]:
            self._coverable |= coverable_mask(self.plan, [start])
            self.coverable_count = int(self._coverable.sum())
            self.covered_count = int((self.covered & self._coverable).sum())
        self._cover(robot, start, count_new=True)
        if not initial:
            self.event(tick, "add", robot, cell=list(start))
        self._update_walled()
        if self.makespan is not None and not self.coverage_complete():
            self.makespan = None  # the robot brought cells nobody could reach before: the run is not done

    def brings_work(self, cell: Cell) -> bool:
        """A robot added on ``cell`` would bring cells to cover: a free cell no robot of the run so far
        can drive to (a room no door joins to theirs)."""
        return self.plan.in_bounds(cell) and self.plan.is_free(cell) and not self._coverable[cell]

    def fail_robot(self, robot: str, tick: int, cell: Cell, why: str = "kill") -> None:
        rec = self.robots[robot]
        if rec.status == Status.FAILED.value:
            return
        rec.status = Status.FAILED.value
        rec.ended_tick = tick
        self._failed_cells[robot] = cell
        self.event(tick, why, robot)
        self._update_walled()
        if self.makespan is None and self.coverage_complete():
            self.makespan = tick  # what was left is walled off now

    def revive_robot(self, robot: str, tick: int, cell: Cell) -> None:
        """A failed robot came back (``rejoin``): it runs again from ``cell``; the cells its body walled
        off are reachable again, and a makespan set because they were walled off is taken back."""
        rec = self.robots[robot]
        if rec.status != Status.FAILED.value:
            return
        rec.status = Status.RUNNING.value
        rec.ended_tick = None
        self._failed_cells.pop(robot, None)
        self.event(tick, "rejoin", robot, cell=list(cell))
        self._update_walled()
        if self.makespan is not None and not self.coverage_complete():
            self.makespan = None

    def end_robot(self, robot: str, tick: int, status: str) -> None:
        rec = self.robots[robot]
        if rec.status in (Status.RUNNING.value,):
            rec.status = status
            rec.ended_tick = tick
            self.event(tick, status, robot)

    def event(self, tick: int, event: str, robot: str | None = None, **extra) -> None:
        e: dict = {"tick": tick, "event": event}
        if robot is not None:
            e["robot"] = robot
        e.update(extra)
        self.events.append(e)

    # -- per tick ------------------------------------------------------------------------------

    def record(self, robot: str, action: Action, cell: Cell, *, moved: bool, bumped: bool,
               fallback: bool = False) -> None:
        """What one robot did this tick; ``cell`` is where it is after the tick."""
        rec = self.robots[robot]
        if action == _FORWARD:
            if moved:
                rec.moves += 1
                rec.path.append(cell)
                if fallback:
                    rec.fallback_moves += 1
                i = cell[0] * self._cols + cell[1]
                covered = self._covered_flat
                if covered[i]:
                    self.repeated_moves += 1
                else:  # self._cover(robot, cell, count_new=True), inline
                    covered[i] = 1
                    if self._coverable_flat[i]:
                        self.covered_count += 1
                    rec.new_cells += 1
            if bumped:
                rec.bumps += 1
        elif action in (_LEFT, _RIGHT):
            rec.turns += 1
        elif action == _WAIT:
            rec.waits += 1

    def record_alone(self, robot: str, actions: list[Action], afters: list[tuple]) -> None:
        """``record`` of each of a robot's ticks in turn, no move a fallback: ``afters[n]`` is
        ``(cell, heading, moved, ...)`` after ``actions[n]`` (``FastForward``'s runs of ticks; a
        FORWARD that did not move bumped)."""
        rec = self.robots[robot]
        cols, covered, coverable = self._cols, self._covered_flat, self._coverable_flat
        for action, after in zip(actions, afters, strict=True):
            if action == _FORWARD:
                if after[2]:
                    cell = after[0]
                    rec.moves += 1
                    rec.path.append(cell)
                    i = cell[0] * cols + cell[1]
                    if covered[i]:
                        self.repeated_moves += 1
                    else:
                        covered[i] = 1
                        if coverable[i]:
                            self.covered_count += 1
                        rec.new_cells += 1
                else:
                    rec.bumps += 1
            elif action in (_LEFT, _RIGHT):
                rec.turns += 1
            elif action == _WAIT:
                rec.waits += 1

    def record_line(self, robot: str, cell: Cell, heading: int, m: int) -> None:
        """``record`` of ``m`` FORWARDs in a row from ``cell`` facing ``heading``, each one moved
        (``FastForward``'s runs straight on; no move a fallback)."""
        rec = self.robots[robot]
        cols, covered = self._cols, self._covered_flat
        dr, dc = STEPS[heading]
        r, c = cell
        rec.moves += m
        # the cells entered, made in C (a zip of a range and a repeat)
        rec.path.extend(zip(range(r + dr, r + (m + 1) * dr, dr), repeat(c, m), strict=True) if dr else
                        zip(repeat(r, m), range(c + dc, c + (m + 1) * dc, dc), strict=True))
        d = dr * cols + dc
        i = r * cols + c + d
        # the m cells entered, as a slice with a positive stride
        sl = slice(i, i + m * d, d) if d > 0 else slice(i + (m - 1) * d, i + 1, -d)
        before = covered[sl]
        new = before.count(0)
        if new:
            self.repeated_moves += m - new
            if self._coverable_flat[sl].count(0) == 0:
                self.covered_count += new
            else:
                self.covered_count += sum(1 for a, b in zip(before, self._coverable_flat[sl], strict=True)
                                          if not a and b)
            covered[sl] = b"\1" * m
            rec.new_cells += new
        else:
            self.repeated_moves += m

    def end_tick(self, tick: int) -> None:
        self.tick = tick
        if self.makespan is None and self.coverage_complete():
            self.makespan = tick

    def _cover(self, robot: str, cell: Cell, *, count_new: bool) -> None:
        i = cell[0] * self._cols + cell[1]
        if not self._covered_flat[i]:
            self._covered_flat[i] = 1
            if self._coverable_flat[i]:
                self.covered_count += 1
            if count_new:
                self.robots[robot].new_cells += 1

    # -- derived -------------------------------------------------------------------------------

    def live_cells(self) -> list[Cell]:
        return [r.path[-1] for rid, r in self.robots.items() if r.status != Status.FAILED.value]

    def _update_walled(self) -> None:
        if not self._failed_cells:
            self._walled[:] = False
            self._walled_count = 0
            return
        live = self.live_cells()
        if not live:
            self._walled[:] = False
            self._walled_count = 0
            return
        reach = coverable_mask(self.plan, live, set(self._failed_cells.values()))
        # walled off: cells the survivors could reach but for the failed bodies in the way; a region
        # no surviving robot can reach at all (its only robots failed) is not walled off but left
        # uncovered (the run is not complete)
        self._walled = self._coverable & coverable_mask(self.plan, live) & ~reach
        self._walled_count = int(self._walled.sum())

    def walled_off(self) -> np.ndarray:
        """Coverable, uncovered cells no surviving robot can reach because failed bodies block them."""
        return self._walled & ~self.covered

    def coverage_complete(self) -> bool:
        """Every coverable cell covered (or walled off by failed bodies).  A run no robot ever joined
        has no coverable cell and is not complete (nothing was covered)."""
        if not self.robots or not self.coverable_count:
            return False
        if self.covered_count >= self.coverable_count:
            return True
        if not self._walled_count:
            return False
        return int((self._coverable & ~self.covered & ~self._walled).sum()) == 0

    @property
    def total_moves(self) -> int:
        return sum(r.moves for r in self.robots.values())

    def coverage_fraction(self) -> float:
        return self.covered_count / self.coverable_count if self.coverable_count else 1.0

    def repetition_rate(self) -> float:
        """Repeated moves / moves made: in [0, 1] at every tick (0 before the first move)."""
        moves = self.total_moves
        return self.repeated_moves / moves if moves else 0.0

    def paper_repetition_rate(self) -> float | None:
        """The paper's (moves - N) / N, for a complete run only (None otherwise), never below 0.

        N is the cells the run had to cover: the coverable ones less those walled off by failed bodies
        (counted in N, a run that walled off more cells than it repeated moves showed 0%)."""
        n = self.coverable_count - int(self.walled_off().sum())
        if not n or not self.coverage_complete():
            return None
        return max(0.0, (self.total_moves - n) / n)

    def default_max_ticks(self) -> int:
        """``default_max_ticks`` for the coverable cells and the robots that started."""
        return default_max_ticks(self.coverable_count, self.initial_robots, self.plan.rows, self.plan.cols)

    def lower_bound(self) -> int:
        """``ceil((N - k) / k)`` moves, k every robot that had a body in the run (added ones too: more robots
        from the start could only finish sooner, so it stays a lower bound; with the starting robots alone
        a run with additions could beat its "bound")."""
        k = max(1, len(self.robots))
        return max(0, math.ceil((self.coverable_count - k) / k))

    def report(self, wall_time_s: float, *, interrupted: bool = False) -> dict:
        """The ``misc-report/1`` dict.  ``interrupted``: the run was stopped (a signal) before it ended;
        such a report says so and is never complete."""
        walled = self.walled_off()
        uncovered = np.argwhere(self._coverable & ~self.covered & ~walled)
        robots = {}
        for rid in sorted(self.robots, key=robot_order):
            r = self.robots[rid]
            robots[rid] = {
                "start": list(r.start),
                "moves": r.moves,
                "new_cells": r.new_cells,
                "turns": r.turns,
                "waits": r.waits,
                "bumps": r.bumps,
                "fallback_moves": r.fallback_moves,
                "status": r.status,
                "path": [list(c) for c in r.path],
            }
        return {
            "schema": REPORT_SCHEMA,
            "map": self.map_name,
            "engine": self.engine,
            "clock": self.clock,
            "policy": self.policy,
            "seed": self.seed,
            "grid": {"rows": self.plan.rows, "cols": self.plan.cols, "cell_size": float(self.plan.cell_size)},
            "coverable_cells": self.coverable_count,
            "covered_cells": self.covered_count,
            "walled_off_cells": int(walled.sum()),
            "complete": self.coverage_complete() and not interrupted,
            "interrupted": interrupted,
            "uncovered": [[int(a), int(b)] for a, b in uncovered],
            "total_moves": self.total_moves,
            "repeated_moves": self.repeated_moves,
            "repetition_rate": round(self.repetition_rate(), 6),
            "paper_repetition_rate": (None if interrupted or (p := self.paper_repetition_rate()) is None
                                      else round(p, 6)),
            "makespan_ticks": self.makespan,
            "ticks": self.tick,
            "lower_bound_moves": self.lower_bound(),
            "robots": robots,
            "events": list(self.events),
            "wall_time_s": round(wall_time_s, 3),
        }


def never_reached(at: int, end: int) -> str:
    """The reason of an ``add-never-joined`` event for an add scheduled past the run's end."""
    return f"scheduled for tick {at}; the run ended at tick {end}"
