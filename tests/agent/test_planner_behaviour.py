"""Each MISC behaviour on a small hand-drawn map, run through the in-process grid engine.

Boundary exploration with the wall on the right, the hand-over at the next robot's initial position,
the right-hand detour round an unknown obstacle, the T-shaped dead ends of the paper's Figure 2
(uncovered heights 1, 2, 3), two robots meeting head-on in a dead end, the GATE case of Figure 3, a
failed robot as an obstacle (walling off a room), and no robot contact ever left as OBSTACLE.  Every
run is also checked by tests/pathcheck.py.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from pathcheck import assert_run_ok, check_run, run_traced

from misc_mapstore.protocol.cells import Cell, step
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED
from misc_world.core.spec import Add, Kill
from misc_world.floorplan import load, parse_ascii
from misc_world.floorplan.groundtruth import coverable, reachable
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch.inprocess import RunConfig


def cfg_of(text: str, k: int | None = None, **kw) -> RunConfig:
    plan = parse_ascii(text, name="hand-drawn")
    starts = dict(plan.starts) if k is None else resolve_starts(plan, k)
    kw.setdefault("max_ticks", 8 * int((~plan.blocked).sum()) + 400)
    return RunConfig(plan=plan, starts=starts, map_name="hand-drawn", **kw)


def run_ok(cfg: RunConfig, label: str = ""):
    res, trace = run_traced(cfg, keep_grids=True)
    assert_run_ok(cfg, res, trace, label=label)
    return res, trace


def events(report: dict, name: str, robot: str | None = None) -> list[dict]:
    return [e for e in report["events"] if e["event"] == name and (robot is None or e.get("robot") == robot)]


def path_of(report: dict, robot: str) -> list[Cell]:
    return [tuple(c) for c in report["robots"][robot]["path"]]


def repeated_moves(report: dict) -> int:
    """Moves into cells already covered (the repetition the paper counts, in moves)."""
    return report["total_moves"] - (report["covered_cells"] - len(report["robots"]))


def head_on_meetings(trace) -> list[tuple[int, str, str]]:
    """Ticks at which two robots stand in adjacent cells, each facing the other."""
    out = []
    for t, (pos, hd) in enumerate(zip(trace.positions, trace.headings, strict=True)):
        ids = sorted(r for r in pos if r in hd)
        for i, a in enumerate(ids):
            for b in ids[i + 1:]:
                if step(pos[a], hd[a]) == pos[b] and step(pos[b], hd[b]) == pos[a]:
                    out.append((t, a, b))
    return out


def longest_standstill(trace, until: int | None = None) -> int:
    """The longest run of ticks before ``until`` in which no body moved."""
    best = cur = 0
    pos = trace.positions[:until]
    for a, b in zip(pos, pos[1:], strict=False):
        cur = cur + 1 if all(b.get(r) == c for r, c in a.items()) else 0
        best = max(best, cur)
    return best


# -- boundary exploration -----------------------------------------------------------------------------

ROOM = """\
##########
#........#
#........#
#........#
#........#
#1.......#
##########
"""


def ring(rows: int, cols: int, start: Cell) -> list[Cell]:
    """The outer ring of a walled rows x cols room, anticlockwise on screen (wall on the right) from
    the bottom-left corner."""
    r1, c1 = rows, cols
    cells = [(r1, c) for c in range(1, c1 + 1)] + [(r, c1) for r in range(r1 - 1, 0, -1)]
    cells += [(1, c) for c in range(c1 - 1, 0, -1)] + [(r, 1) for r in range(2, r1)]
    assert cells[0] == start
    return cells


def test_boundary_exploration_keeps_the_wall_on_the_right():
    cfg = cfg_of(ROOM)
    res, trace = run_ok(cfg, "room K=1")
    plan, rep = cfg.plan, res.report
    start = cfg.starts["1"]
    # the first decision: own cell COVERED, the bumped right cell OBSTACLE, the left cell PLANNED
    h0 = trace.headings[1]["1"]
    g1 = trace.grids[1]
    assert h0 == 1, "a robot in the bottom-left corner starts east, the wall on its right"
    assert g1[start] == COVERED
    assert g1[step(start, (h0 + 1) % 4)] == OBSTACLE, "right contact not written OBSTACLE"
    assert g1[step(start, (h0 + 3) % 4)] == PLANNED, "left cell not PLANNED"
    # the first moves follow the outer ring, wall on the right
    boundary = ring(5, 8, start)
    assert path_of(rep, "1")[:len(boundary)] == boundary
    handover = events(rep, "hand-over", "1")
    assert handover, "no hand-over when the robot came back to its own start"
    t_end = handover[0]["tick"]
    assert abs(trace.positions[t_end]["1"][0] - start[0]) + abs(trace.positions[t_end]["1"][1] - start[1]) <= 1
    for t in range(1, t_end):
        cell, h = trace.positions[t]["1"], trace.headings[t]["1"]
        right, left = step(cell, (h + 1) % 4), step(cell, (h + 3) % 4)
        assert not plan.is_free(right), f"tick {t}: boundary robot at {cell} heading {h} has no wall on its right"
        assert trace.grids[t + 1][right] == OBSTACLE, f"tick {t}: right contact {right} not OBSTACLE"
        if plan.is_free(left):
            assert trace.grids[t + 1][left] >= PLANNED, f"tick {t}: left cell {left} not planned"


@pytest.mark.parametrize("case", ["start-in-the-middle", "added-in-the-middle"])
def test_robot_away_from_any_wall_drives_until_it_bumps(case):
    """A robot with no wall around it (started or added mid-room, --start / --add ID@T=R,C) drives
    ahead until it bumps, then explores with the wall on its right; it must not turn on the spot."""
    plan = load("open")
    middle = (plan.rows // 2, plan.cols // 2)
    if case == "start-in-the-middle":
        cfg = RunConfig(plan=plan, starts={"1": middle}, max_ticks=2000)
    else:  # the only other robot dies right after the addition
        cfg = RunConfig(plan=plan, starts={"1": (plan.rows - 1, 0)}, adds=[Add("2", 5, middle)],
                        kills=[Kill("1", 6)], max_ticks=2000)
    res, trace = run_traced(cfg)
    robot = "1" if case == "start-in-the-middle" else "2"
    r = res.report["robots"][robot]
    assert r["moves"] > 0, f"robot {robot} at {middle} made {r['turns']} turns and no move"
    assert_run_ok(cfg, res, trace, label=case)


# -- the hand-over ------------------------------------------------------------------------------------

HAND_CORNERS = """\
###########
#........2#
#.........#
#.........#
#.........#
#1........#
###########
"""

HAND_MIDWALL = """\
###########
#....2....#
#.........#
#.........#
#.........#
#1........#
###########
"""


def path_index_at(trace, robot: str, tick: int) -> int:
    """The index in the robot's path of the cell it stands on at ``tick``."""
    cells = [p[robot] for p in trace.positions[:tick + 1] if robot in p]
    return sum(a != b for a, b in zip(cells, cells[1:], strict=False))


def left_cells(trace, robot: str, until: int) -> set[Cell]:
    out = set()
    for t in range(until + 1):
        if robot in trace.headings[t]:
            out.add(step(trace.positions[t][robot], (trace.headings[t][robot] + 3) % 4))
    return out


@pytest.mark.parametrize("text", [HAND_CORNERS, HAND_MIDWALL], ids=["corner-starts", "mid-wall-start"])
def test_hand_over_at_the_next_robots_start_onto_its_ring(text):
    cfg = cfg_of(text)
    res, trace = run_ok(cfg, "hand-over")
    rep = res.report
    for me, other in (("1", "2"), ("2", "1")):
        ev = events(rep, "hand-over", me)
        assert ev, f"robot {me}: no hand-over event"
        t = ev[0]["tick"]
        here, there = trace.positions[t][me], cfg.starts[other]
        assert abs(here[0] - there[0]) + abs(here[1] - there[1]) <= 1, \
            f"robot {me} handed over at {here}, not at robot {other}'s start {there}"
        planned_by_other = left_cells(trace, other, t)
        planned_by_me = left_cells(trace, me, t)
        path = path_of(rep, me)
        i = path_index_at(trace, me, t)
        assert path[i] == here
        nxt = path[i + 1:i + 5]
        assert len(nxt) == 4
        on_other_ring = [c for c in nxt if c in planned_by_other]
        assert len(on_other_ring) >= 3, \
            f"robot {me} after the hand-over went {nxt}, not along robot {other}'s ring"
        assert sum(c in planned_by_me and c not in planned_by_other for c in nxt) <= 1, \
            f"robot {me} ran back along its own fresh plan {nxt}"


TWO_ROOMS_DOOR1 = """\
#####################
#.........#.........#
#.........#.........#
#.........#.........#
#...................#
#.........#.........#
#1........#.........#
#####################
"""


def test_room_behind_a_one_cell_door_is_covered_before_the_robot_walks_back_out():
    """A single robot's boundary walk enters the second room through a one-cell door.  Coming back to
    the door from inside, the door cell is its own COVERED trail: the planner keeps what is covered on
    its right and spirals into that room (covering it whole, as the paper's GATE rule wants) instead of
    walking the boundary back through the door as a literal reading of the boundary phase would.  (The
    literal reading was tried: mean repetition went from 15.7% to 23.1% on 80 random maps and from 9.4%
    to 17.0% on the built-ins.)  So the door is passed exactly
    twice: in, and out once the room is done."""
    cfg = cfg_of(TWO_ROOMS_DOOR1)
    res, trace = run_ok(cfg, "two rooms, door 1, K=1")
    door = (4, 10)
    path = path_of(res.report, "1")
    passes = [i for i, c in enumerate(path) if c == door]
    assert len(passes) == 2, f"door passed at path indices {passes}"
    # every cell of the far room is covered between the two passes
    first, second = passes
    far = {c for c in map(tuple, path) if c[1] > 10}
    inside = {tuple(c) for c in path[first:second]}
    assert far <= inside, f"far-room cells covered only after leaving: {sorted(far - inside)[:5]}"
    assert res.report["complete"]


# -- the right-hand detour round an unknown obstacle --------------------------------------------------

DETOUR_1 = """\
##############
#............#
#............#
#............#
#............#
#............#
#............#
#.....#......#
#............#
#1...........#
##############
"""

DETOUR_2 = """\
###############
#.............#
#.............#
#.............#
#.............#
#.............#
#.............#
#.....##......#
#.............#
#1............#
###############
"""


@pytest.mark.parametrize("text", [DETOUR_1, DETOUR_2], ids=["pillar-1", "pillar-2"])
def test_right_hand_detour_round_an_unknown_obstacle(text):
    """The third ring runs into an obstacle no ring had touched: the robot walks round it with the
    obstacle on its right, over the cells above it, and rejoins the planned ring right after it."""
    cfg = cfg_of(text)
    res, trace = run_ok(cfg, "detour")
    plan = cfg.plan
    obstacle = [(int(r), int(c)) for r, c in np.argwhere(plan.blocked[1:-1, 1:-1]) + 1]
    row = obstacle[0][0]
    c0, c1 = min(c for _, c in obstacle), max(c for _, c in obstacle)
    path = path_of(res.report, "1")
    i = path.index((row, c0 - 1))
    j = next(k for k in range(i + 1, len(path)) if path[k][0] == row)
    assert path[j] == (row, c1 + 1), f"rejoined the ring at {path[j]}, not right after the obstacle"
    detour = path[i + 1:j]
    assert detour == [(row - 1, c) for c in range(c0 - 1, c1 + 2)], f"detour {detour}"
    for c in detour:  # the obstacle stays on the right: every detour cell touches it
        assert any(max(abs(c[0] - o[0]), abs(c[1] - o[1])) == 1 for o in obstacle)
    for o in obstacle:
        assert res.grid.array[o] == OBSTACLE


# -- T-shaped dead ends (Figure 2) --------------------------------------------------------------------


def tee_room(width: int, depth: int = 4, rows: int = 8, cols: int = 16, off: int = 6) -> str:
    lines = ["#" * (cols + 2)]
    for _ in range(depth):
        lines.append("#" * off + "." * width + "#" * (cols + 2 - off - width))
    lines += ["#" + "." * cols + "#"] * rows
    lines.append("#" * (cols + 2))
    return "\n".join(lines) + "\n"


def shortest_to_work(grid: np.ndarray, start: Cell) -> int | None:
    """Moves from ``start`` to the nearest PLANNED cell over known free cells (PLANNED or COVERED)."""
    rows, cols = grid.shape
    dist = {start: 0}
    q = deque([start])
    while q:
        u = q.popleft()
        for h in range(4):
            v = step(u, h)
            if 0 <= v[0] < rows and 0 <= v[1] < cols and v not in dist and grid[v] in (PLANNED, COVERED):
                dist[v] = dist[u] + 1
                if grid[v] == PLANNED:
                    return dist[v]
                q.append(v)
    return None


def dead_end_trips(trace, robot: str) -> list[tuple[int, Cell, int]]:
    """(tick, from, moves) of every run of moves over covered cells that ends on a new cell."""
    seen = np.zeros_like(trace.grids[0], dtype=bool)
    out, cur = [], None
    pos = trace.positions
    for t in range(len(pos)):
        if t and robot in pos[t] and pos[t][robot] != pos[t - 1].get(robot):
            c = pos[t][robot]
            if seen[c]:
                cur = cur or [t - 1, pos[t - 1][robot], 0]
                cur[2] += 1
            elif cur is not None:
                out.append((cur[0], cur[1], cur[2] + 1))
                cur = None
        for c in pos[t].values():
            seen[c] = True
    return out


@pytest.mark.parametrize("k", [1, 2, 3])
@pytest.mark.parametrize("height", [1, 2, 3])
def test_t_shaped_dead_end(height, k, record_property):
    """A protrusion of width height+2: after the boundary its uncovered part is ``height`` cells
    across (CD = height * d), the T-shaped dead end of Figure 2."""
    depth = 4
    cfg = cfg_of(tee_room(height + 2, depth), k)
    res, trace = run_ok(cfg, f"T height {height} K={k}")
    rep = res.report
    rep_moves = repeated_moves(rep)
    record_property("repeated_moves", rep_moves)
    record_property("repetition_rate", rep["repetition_rate"])
    bound = 2 * depth + height + 2
    assert rep_moves <= bound, f"{rep_moves} repeated moves for one dead end (bound {bound})"
    assert all(r["status"] == "done" for r in rep["robots"].values())


@pytest.mark.parametrize("name", ["tee-h1", "tee-h2", "tee-h3", "tee1", "tee2", "tee3", "tees"])
def test_dead_end_trip_goes_to_the_nearest_planned_cell(name):
    """A robot with no planned cell around it goes to the nearest PLANNED cell of the shared map by a
    shortest path over known free cells (one robot: no other robot's claim changes its choice)."""
    if name.startswith("tee-h"):
        cfg = cfg_of(tee_room(int(name[-1]) + 2), 1)
    else:
        plan = load(name)
        cfg = RunConfig(plan=plan, starts=resolve_starts(plan, 1), map_name=name, max_ticks=20000)
    res, trace = run_ok(cfg, name)
    for t, cell, moves in dead_end_trips(trace, "1"):
        best = shortest_to_work(trace.grids[t + 1], cell)
        assert best == moves, f"tick {t}: trip from {cell} took {moves} moves, the nearest planned cell is {best}"


# -- two robots meeting head-on in a dead end (section 3.2, CD = 2d) ----------------------------------

HEAD_ON_1 = """\
##################
#....#############
#....#############
#....1..........2#
#....#############
##################
"""

HEAD_ON_2 = """\
##################
#....#############
#....#############
#....1..........2#
#...............3#
##################
"""

HEAD_ON_3 = """\
##################
#3...#############
#....#############
#....1..........2#
#....#############
##################
"""


@pytest.mark.parametrize("text", [HEAD_ON_1, HEAD_ON_2, HEAD_ON_3], ids=["1-wide", "2-wide", "1-wide-K3"])
def test_head_on_in_a_dead_end_without_deadlock(text):
    cfg = cfg_of(text)
    res, trace = run_ok(cfg, "head-on")
    rep = res.report
    n = rep["coverable_cells"]
    assert all(r["status"] == "done" for r in rep["robots"].values()), rep["robots"]
    assert rep["ticks"] <= 3 * n, f"{rep['ticks']} ticks for {n} cells"
    # contention costs a few waits, never a standstill while work is left
    assert longest_standstill(trace, rep["makespan_ticks"]) <= 6
    if text is HEAD_ON_1:
        assert head_on_meetings(trace), "the robots never met head-on (the map is built so that they must)"
        # the corridor is fully covered, never taken for a wall
        assert all(res.grid.array[3, c] == COVERED for c in range(5, 17))


# -- GATE cells (Figure 3) ----------------------------------------------------------------------------


def figure3(door: int, width: int = 16) -> str:
    """Room A above a big room B, joined by an entrance ``door`` cells wide, narrower than room A."""
    lines = ["#" * (width + 2)]
    lines += ["#####" + "." * 8 + "#" * (width - 11)] * 6
    lines.append("#######" + "." * door + "#" * (width - 5 - door))
    lines += ["#" + "." * width + "#"] * 8
    lines.append("#" * (width + 2))
    return "\n".join(lines) + "\n"


DOOR_ROW, DOOR_COLS = 7, range(7, 10)


def gate_stack_discipline(report: dict) -> list[str]:
    """Each robot's own GATEs are closed in reverse order of setting."""
    problems = []
    stacks: dict[str, list] = {}
    for e in report["events"]:
        if e["event"] == "gate-set":
            stacks.setdefault(e["robot"], []).append(e["cell"])
        elif e["event"] == "gate-closed":
            st = stacks.get(e["robot"], [])
            if not st or st[-1] != e["cell"]:
                problems.append(f"robot {e['robot']} closed GATE {e['cell']} at tick {e['tick']}, its stack {st}")
            else:
                st.pop()
    return problems


@pytest.mark.parametrize("policy", ["paper", "rejoin"])
@pytest.mark.parametrize("k", [1, 2, 3])
def test_gate_at_a_narrow_entrance(k, policy):
    cfg = cfg_of(figure3(3), k, policy=policy)
    res, trace = run_ok(cfg, f"Figure 3 K={k} {policy}")
    rep = res.report
    gates = events(rep, "gate-set")
    assert gates, "no GATE set at the narrow entrance"
    assert any(abs(e["cell"][0] - DOOR_ROW) <= 2 and e["cell"][1] in DOOR_COLS for e in gates), \
        f"no GATE at the entrance: {[e['cell'] for e in gates]}"
    assert gate_stack_discipline(rep) == []
    statuses = {rid: r["status"] for rid, r in rep["robots"].items()}
    if policy == "rejoin":
        assert set(statuses.values()) == {"done"}, statuses
    else:
        assert set(statuses.values()) <= {"done", "stopped"}, statuses
        for rid, st in statuses.items():
            if st == "stopped":
                assert events(rep, "gate-set", rid), f"robot {rid} stopped without a GATE of its own"


def test_paper_policy_stops_a_robot_at_its_gate_and_still_completes():
    """The paper: at least one robot stops because its GATE's other side was covered by another."""
    stopped = []
    for door in (3, 4):
        for k in (2, 3, 4):
            cfg = cfg_of(figure3(door), k, policy="paper")
            res, trace = run_ok(cfg, f"Figure 3 door {door} K={k} paper")
            assert gate_stack_discipline(res.report) == []
            stopped += [(door, k, rid) for rid, r in res.report["robots"].items() if r["status"] == "stopped"]
    assert stopped, "policy paper never stopped a robot at a GATE"


# -- a failed robot is an obstacle --------------------------------------------------------------------

DUMBBELL = """\
######################
#.......######.......#
#.......######.......#
#1...................#
#.......######.......#
#......2######.......#
######################
"""
CORRIDOR = {(3, c) for c in range(8, 14)}


def find_walling_kill(cfg: RunConfig) -> tuple[str, int]:
    """A (robot, tick) at which the robot stands in the corridor, every other robot is on one side,
    and uncovered cells lie on the other: killing it there walls them off."""
    res, trace = run_traced(cfg)
    cov = coverable(cfg.plan, cfg.starts)
    seen = np.zeros_like(cov)
    for t, pos in enumerate(trace.positions):
        for c in pos.values():
            seen[c] = True
        for rid, c in pos.items():
            if c not in CORRIDOR:
                continue
            others = [o for r, o in pos.items() if r != rid]
            reach = reachable(cfg.plan, others, [c])
            if (cov & ~reach & ~seen).sum() >= 5:
                return rid, t
    raise AssertionError("no tick at which a kill walls off a room")


def test_failed_robot_in_a_corridor_walls_off_the_room_behind_it():
    base = cfg_of(DUMBBELL)
    victim, tick = find_walling_kill(base)
    cfg = cfg_of(DUMBBELL, kills=[Kill(victim, tick)])
    res, trace = run_ok(cfg, f"dumbbell kill {victim}@{tick}")
    rep = res.report
    assert rep["walled_off_cells"] >= 5 and rep["complete"]
    assert rep["robots"][victim]["status"] == "failed"
    assert all(r["status"] == "done" for rid, r in rep["robots"].items() if rid != victim)
    body = tuple(rep["robots"][victim]["path"][-1])
    assert body in CORRIDOR
    for t in range(tick, len(trace.positions)):
        assert trace.positions[t][victim] == body
    assert rep["covered_cells"] + rep["walled_off_cells"] == rep["coverable_cells"]


def test_failed_robot_in_the_open_is_walked_round_and_its_work_done():
    plan = load("open")
    starts = resolve_starts(plan, 3)
    for tick in (5, 20, 40):
        cfg = RunConfig(plan=plan, starts=starts, map_name="open", kills=[Kill("2", tick)], max_ticks=3000)
        res, trace = run_traced(cfg)
        assert_run_ok(cfg, res, trace, label=f"open K=3 kill 2@{tick}")
        rep = res.report
        assert rep["walled_off_cells"] == 0
        assert rep["covered_cells"] == rep["coverable_cells"]
        assert rep["robots"]["2"]["status"] == "failed"


# -- a robot contact is never written as OBSTACLE -----------------------------------------------------


@pytest.mark.parametrize("name,k", [("open", 8), ("spiral", 6), ("maze", 6), ("pillars", 6), ("paper", 6),
                                    ("gates", 5), ("cave", 6), ("head-on", 2), ("corridor", 4)])
def test_robot_contact_never_left_as_obstacle(name, k):
    if name == "head-on":
        cfg = cfg_of(HEAD_ON_1)
    elif name == "corridor":
        cfg = cfg_of("#" * 22 + "\n#" + "." * 20 + "#\n" + "#" * 22 + "\n", k)
    else:
        plan = load(name)
        cfg = RunConfig(plan=plan, starts=resolve_starts(plan, k), map_name=name,
                        max_ticks=8 * int((~plan.blocked).sum()) + 400)
    res, trace = run_traced(cfg)
    problems = check_run(cfg, res, trace)
    cov = coverable(cfg.plan, cfg.starts)
    bad = np.argwhere(cov & (res.grid.array == OBSTACLE))
    assert bad.size == 0, f"coverable cells left OBSTACLE: {bad[:6].tolist()}"
    assert problems == []
