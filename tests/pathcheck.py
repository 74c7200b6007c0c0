"""An independent checker of a run's report against the floor plan.

It uses neither the planner nor the run recorder: only the floor plan (``plan.can_move``), the ground
truth (``misc_world.floorplan.groundtruth``), the tick-resolved positions of every body (recorded through the
``on_tick`` hook of ``misc_world.launch.inprocess.run`` from ``core.engine.occupied()``) and the report.

- ``Trace``: the per-tick positions and headings; ``trace.hook`` is the ``on_tick`` callback.
- ``run_traced(cfg) -> (RunResult, Trace)``: one run with a trace.
- ``check_run(cfg, result, trace) -> list[str]``: every problem found (empty: all fine).
- ``assert_run_ok(cfg, result, trace)``: raise AssertionError listing the problems.

What is checked:
- every tick: no two bodies in one cell, every body on a free cell, every body stays or makes one
  drivable 4-adjacent step, no two robots swap cells, a robot entering a cell another body has just
  left moves in that body's direction (the engine's follow rule), failed and ended bodies never move;
- the per-tick positions, with repeats removed, equal each robot's report ``path``, and every path's
  consecutive cells are 4-adjacent and drivable, never entering a blocked cell;
- the union of all paths equals the coverable set (ground truth over all start cells, added robots
  included) minus the walled-off cells (recomputed: coverable cells reachable from the surviving
  robots' final cells, but not when the failed robots' final cells are blocked, and not covered); the report's
  counts, ``complete``, ``uncovered``, ``moves``, ``total_moves``, ``new_cells``, ``repeated_moves``,
  ``repetition_rate`` (repeated / moves), ``paper_repetition_rate`` ((moves - N) / N, N less the walled-off cells, complete runs only)
  and ``lower_bound_moves`` agree with that;
- the final shared map: no coverable cell is OBSTACLE (a robot contact is never written as a wall,
  and a cell some robot stood on is COVERED), and every COVERED cell lies on some path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from misc_mapstore.protocol.cells import Cell
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, Grid
from misc_world.floorplan.groundtruth import coverable, reachable
from misc_world.floorplan.plan import FloorPlan
from misc_world.floorplan.starts import start_heading
from misc_world.launch.inprocess import RunConfig, RunResult, run

Positions = dict[str, Cell]


@dataclass
class Trace:
    """Tick-resolved bodies: ``positions[t]`` is where every body is at the start of tick ``t``
    (``t = 0`` the initial starts; robots added at tick ``t`` first appear in ``positions[t + 1]``)."""

    positions: list[Positions] = field(default_factory=list)
    headings: list[dict[str, int]] = field(default_factory=list)
    grids: list[np.ndarray] | None = None  # ``grids[t]``: the shared map at the start of tick t, if kept

    @classmethod
    def start(cls, cfg: RunConfig, *, keep_grids: bool = False) -> Trace:
        grids = [np.zeros((cfg.plan.rows, cfg.plan.cols), dtype=np.uint8)] if keep_grids else None
        # the engine gives a joining robot the heading start_heading() picks (misc_world.launch.inprocess)
        heads = {r: start_heading(cfg.plan, c) for r, c in cfg.starts.items()}
        return cls([dict(cfg.starts)], [heads], grids)

    def hook(self, tick: int, core, grid: Grid, planners) -> None:
        eng = core.engine
        occ = eng.occupied()
        while len(self.positions) < tick:  # a tick without a call (never expected) keeps the last state
            self.positions.append(dict(self.positions[-1]))
            self.headings.append(dict(self.headings[-1]))
            if self.grids is not None:
                self.grids.append(self.grids[-1].copy())
        self.positions.append({r: (int(c[0]), int(c[1])) for r, c in occ.items()})
        self.headings.append({r: eng.state(r).heading for r in occ})
        if self.grids is not None:
            self.grids.append(grid.array.copy())

    def cells_of(self, robot: str) -> list[tuple[int, Cell]]:
        """(tick, cell) of a robot at every tick it has a body."""
        return [(t, p[robot]) for t, p in enumerate(self.positions) if robot in p]


def run_traced(cfg: RunConfig, *, keep_grids: bool = False) -> tuple[RunResult, Trace]:
    trace = Trace.start(cfg, keep_grids=keep_grids)
    res = run(cfg, on_tick=trace.hook)
    return res, trace


def _adjacent(a: Cell, b: Cell) -> bool:
    return abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1


def _dedup(cells: list[Cell]) -> list[Cell]:
    out: list[Cell] = []
    for c in cells:
        if not out or out[-1] != c:
            out.append(c)
    return out


def _end_ticks(report: dict) -> dict[str, int]:
    """The tick from which each failed/ended robot's body must stay put."""
    out: dict[str, int] = {}
    for e in report["events"]:
        r = e.get("robot")
        if r is not None and e["event"] in ("kill", "lost", "done", "stopped", "failed") and r not in out:
            out[r] = int(e["tick"])
    return out


def check_positions(plan: FloorPlan, trace: Trace, report: dict) -> list[str]:
    """Tick-by-tick body checks (see the module doc)."""
    problems: list[str] = []
    pos = trace.positions
    ends = _end_ticks(report)
    for t, p in enumerate(pos):
        cells = list(p.values())
        if len(set(cells)) != len(cells):
            seen: dict[Cell, str] = {}
            for r, c in p.items():
                if c in seen:
                    problems.append(f"tick {t}: robots {seen[c]} and {r} both in cell {list(c)}")
                seen[c] = r
        for r, c in p.items():
            if not plan.is_free(c):
                problems.append(f"tick {t}: robot {r} on blocked cell {list(c)}")
        if t == 0:
            continue
        prev = pos[t - 1]
        by_cell_prev = {c: r for r, c in prev.items()}
        for r, c in p.items():
            if r not in prev:
                continue
            a = prev[r]
            if a == c:
                continue
            if not _adjacent(a, c):
                problems.append(f"tick {t - 1}->{t}: robot {r} jumped {list(a)} -> {list(c)}")
                continue
            if not plan.can_move(a, c):
                problems.append(f"tick {t - 1}->{t}: robot {r} drove {list(a)} -> {list(c)} through a wall")
            if r in ends and t - 1 >= ends[r]:
                problems.append(f"tick {t - 1}->{t}: robot {r} moved after it failed or ended (tick {ends[r]})")
            other = by_cell_prev.get(c)
            if other is not None and other != r:
                oc = p.get(other)
                if oc == a:
                    problems.append(f"tick {t - 1}->{t}: robots {r} and {other} swapped cells {list(a)}, {list(c)}")
                elif oc is None or oc == c:
                    pass  # reported as a shared cell above
                elif (oc[0] - c[0], oc[1] - c[1]) != (c[0] - a[0], c[1] - a[1]):
                    problems.append(f"tick {t - 1}->{t}: robot {r} entered {list(c)} as robot {other} left it "
                                    f"in another direction")
    return problems


def check_run(cfg: RunConfig, result: RunResult, trace: Trace, *, expect_complete: bool = True) -> list[str]:
    """All problems of one run (empty list: the run is right)."""
    plan = cfg.plan
    report = result.report
    problems = check_positions(plan, trace, report)
    robots = report["robots"]
    # membership: the configured starts, plus the adds that were not refused
    refused = {e["robot"] for e in report["events"] if e["event"] == "add-refused"}
    last = min(report["ticks"], cfg.max_ticks - 1)  # adds due later never happened
    expected = set(cfg.starts) | {a.robot for a in cfg.adds if a.robot not in refused and a.tick <= last}
    if set(robots) != expected:
        problems.append(f"robots in the report {sorted(robots)} != expected {sorted(expected)}")
    for rid, cell in cfg.starts.items():
        if rid in robots and tuple(robots[rid]["start"]) != tuple(cell):
            problems.append(f"robot {rid}: report start {robots[rid]['start']} != configured {list(cell)}")
    for a in cfg.adds:
        if (a.robot in robots and a.robot not in cfg.starts and a.cell is not None
                and tuple(robots[a.robot]["start"]) != tuple(a.cell)):
            problems.append(f"added robot {a.robot}: start {robots[a.robot]['start']} != asked {list(a.cell)}")
    # paths: report vs tick-resolved positions; drivable 4-adjacent steps
    union = np.zeros((plan.rows, plan.cols), dtype=bool)
    final: dict[str, Cell] = {}
    total = 0
    for rid, r in robots.items():
        path = [tuple(c) for c in r["path"]]
        if not path or path[0] != tuple(r["start"]):
            problems.append(f"robot {rid}: path does not begin at its start {r['start']}")
            continue
        for i, (a, b) in enumerate(zip(path, path[1:], strict=False)):
            if not _adjacent(a, b):
                problems.append(f"robot {rid}: path step {i} {list(a)} -> {list(b)} not 4-adjacent")
            elif not plan.can_move(a, b):
                problems.append(f"robot {rid}: path step {i} {list(a)} -> {list(b)} not drivable")
        for c in path:
            if not plan.is_free(c):
                problems.append(f"robot {rid}: path enters blocked cell {list(c)}")
            else:
                union[c] = True
        traced = [c for _, c in trace.cells_of(rid)]
        if rid not in cfg.starts:
            # an added robot: its join cell is the report's start; it must have been free then
            join = next((t for t, p in enumerate(trace.positions) if rid in p), None)
            if join is not None and join > 0:
                before = trace.positions[join - 1]
                if path[0] in before.values():
                    problems.append(f"added robot {rid}: start {list(path[0])} was occupied when it joined")
            traced = [path[0], *traced]
        if _dedup(traced) != path:
            problems.append(f"robot {rid}: report path ({len(path)} cells) differs from the traced positions "
                            f"({len(_dedup(traced))} cells)")
        if r["moves"] != len(path) - 1:
            problems.append(f"robot {rid}: moves {r['moves']} != path length - 1 = {len(path) - 1}")
        total += len(path) - 1
        final[rid] = path[-1]
    if report["total_moves"] != total:
        problems.append(f"total_moves {report['total_moves']} != sum of path lengths - 1 = {total}")
    # coverable set over every start cell (added robots included), walled-off cells recomputed
    starts = [tuple(r["start"]) for r in robots.values()]
    cov = coverable(plan, starts)
    n = int(cov.sum())
    if report["coverable_cells"] != n:
        problems.append(f"coverable_cells {report['coverable_cells']} != ground truth {n}")
    failed = [rid for rid, r in robots.items() if r["status"] == "failed"]
    survivors = [final[rid] for rid in robots if rid not in failed and rid in final]
    if failed and survivors:
        reach = reachable(plan, survivors, [final[rid] for rid in failed if rid in final])
        # only what the bodies cut off: a region no survivor reaches even past them is not walled off
        walled = cov & reachable(plan, survivors) & ~reach & ~union
    else:
        walled = np.zeros_like(cov)
    if union.any() and (union & ~cov).any():
        problems.append(f"paths leave the coverable set at {np.argwhere(union & ~cov)[:5].tolist()}")
    missing = cov & ~union & ~walled
    if report["walled_off_cells"] != int(walled.sum()):
        problems.append(f"walled_off_cells {report['walled_off_cells']} != recomputed {int(walled.sum())}")
    covered = int((union & cov).sum())
    if report["covered_cells"] != covered:
        problems.append(f"covered_cells {report['covered_cells']} != cells on paths {covered}")
    if sorted(map(list, report["uncovered"])) != sorted(np.argwhere(missing).tolist()):
        problems.append(f"uncovered {report['uncovered'][:5]} != recomputed {np.argwhere(missing)[:5].tolist()}")
    complete = not missing.any()
    if report["complete"] != complete:
        problems.append(f"report complete={report['complete']} but recomputed {complete}")
    if expect_complete and not complete:
        problems.append(f"coverage incomplete: {int(missing.sum())} cells uncovered, e.g. "
                        f"{np.argwhere(missing)[:6].tolist()} (ticks {report['ticks']}, statuses "
                        f"{ {rid: r['status'] for rid, r in robots.items()} })")
    new_sum = sum(r["new_cells"] for r in robots.values())
    if new_sum != int(union.sum()):
        problems.append(f"sum of new_cells {new_sum} != cells on paths {int(union.sum())}")
    # repetition: a move into a cell covered before (by the trace, tick by tick), over all moves
    seen: set[Cell] = set()
    prev: Positions = {}
    repeated = 0
    for pos in trace.positions:
        for rid, c in pos.items():
            if rid not in prev and rid in robots:  # a robot joins on its start (and may move at once)
                was = tuple(robots[rid]["start"])
                seen.add(was)
            else:
                was = prev.get(rid, c)
            if was != c and c in seen:
                repeated += 1
        seen.update(pos.values())
        prev = pos
    if report["repeated_moves"] != repeated:
        problems.append(f"repeated_moves {report['repeated_moves']} != moves into covered cells = {repeated}")
    rate = round(repeated / total, 6) if total else 0.0
    if not math.isclose(report["repetition_rate"], rate, abs_tol=1e-6) or not 0 <= report["repetition_rate"] <= 1:
        problems.append(f"repetition_rate {report['repetition_rate']} != repeated / moves = {rate}")
    to_cover = n - int(walled.sum())  # the paper's N: the coverable cells less the walled-off ones
    paper = round(max(0.0, (total - to_cover) / to_cover), 6) if to_cover and complete else None
    got = report["paper_repetition_rate"]
    if (got is None) != (paper is None) or (paper is not None and not math.isclose(got, paper, abs_tol=1e-6)):
        problems.append(f"paper_repetition_rate {got} != (moves - N) / N for a complete run = {paper}")
    k = max(1, len(report["robots"]))  # every robot that had a body: the starting ones and the added ones
    lb = max(0, math.ceil((n - k) / k))
    if report["lower_bound_moves"] != lb:
        problems.append(f"lower_bound_moves {report['lower_bound_moves']} != ceil((N - k) / k) = {lb}")
    mk = report["makespan_ticks"]
    if complete and (mk is None or mk > report["ticks"]):
        problems.append(f"makespan_ticks {mk} for a complete run of {report['ticks']} ticks")
    if complete and not cfg.kills and not cfg.adds and mk is not None:
        # without faults and additions: the first tick after which the traced bodies covered everything
        seen = np.zeros_like(cov)
        first = None
        for t, p in enumerate(trace.positions):
            for c in p.values():
                seen[c] = True
            if first is None and not (cov & ~seen).any():
                first = t
        if first != mk:
            problems.append(f"makespan_ticks {mk} != first tick the traced bodies covered every cell {first}")
    bodies = [final[rid] for rid in failed if rid in final]
    problems += check_final_grid(plan, result.grid, cov, union, bodies)
    return problems


def check_final_grid(plan: FloorPlan, grid: Grid, cov: np.ndarray, union: np.ndarray,
                     failed_bodies: list[Cell] = ()) -> list[str]:
    """No coverable cell is OBSTACLE in the final shared map, except where a failed robot's body
    stands (a failed robot is an obstacle; one killed before it wrote its own cell may be bumped);
    COVERED only where a robot stood."""
    problems = []
    arr = grid.array.reshape(plan.rows, plan.cols)
    obstacle = cov & (arr == OBSTACLE)
    for c in failed_bodies:
        obstacle[c] = False
    bad = np.argwhere(obstacle)
    if bad.size:
        problems.append(f"{len(bad)} coverable cells left OBSTACLE in the shared map (a robot contact written "
                        f"as a wall?): {bad[:6].tolist()}")
    ghost = np.argwhere((arr == COVERED) & ~union)
    if ghost.size:
        problems.append(f"cells COVERED in the shared map that no robot stood on: {ghost[:6].tolist()}")
    return problems


def assert_run_ok(cfg: RunConfig, result: RunResult, trace: Trace, *, expect_complete: bool = True,
                  label: str = "") -> None:
    problems = check_run(cfg, result, trace, expect_complete=expect_complete)
    if problems:
        head = f"{label}: " if label else ""
        raise AssertionError(head + f"{len(problems)} problems:\n  " + "\n  ".join(problems[:25]))


def strip_wall_time(report: dict) -> dict:
    return {k: v for k, v in report.items() if k != "wall_time_s"}
