"""Searches kept across ticks (``switches.MEMO``): ``free_work``'s search for the nearest work cell
(``team._nearest_work_cell``) against the search cell by cell it replaced, its memo (``team._FreeMemo``)
against a fresh search after random changes, and whole runs with the memo against runs without it."""

from __future__ import annotations

import random
from collections import deque

import numpy as np

import misc_agent.planner.switches as switches
import misc_agent.planner.team as team
from misc_agent.planner.team import _FreeMemo, _nearest_work_cell, _piece
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN

STATES = [COVERED] * 6 + [PLANNED, OBSTACLE, OBSTACLE, UNKNOWN]


def _search_loop(st, s, block, edges, work: set[int], rows, cols, limit):
    """The search as ``_free_work`` made it before (a deque and a set of work cells): (target, prev)."""
    south, last = rows * cols - cols, cols - 1
    prev = {s: -1}
    q = deque([s])
    target = -1
    while q and target < 0 and len(prev) < limit:
        i = q.popleft()
        c = i % cols
        ei = edges.get(i) if edges else None
        for j, ok in ((i - cols, i >= cols), (i + 1, c != last), (i + cols, i < south), (i - 1, c != 0)):
            if not ok or j in prev or j in block or (ei is not None and j in ei) or st[j] == OBSTACLE:
                continue
            prev[j] = i
            if j in work:
                target = j
                break
            if st[j] != UNKNOWN:
                q.append(j)
    return target, prev


def _case(rng: random.Random):
    rows, cols = rng.randint(1, 24), rng.randint(1, 24)
    n = rows * cols
    st = bytearray(rng.choice(STATES) for _ in range(n))
    work = {i for i in range(n) if rng.random() < rng.choice((0.0, 0.01, 0.05, 0.2))}
    block = {rng.randrange(-3, n + 3) for _ in range(rng.randint(0, 4))}
    edges: dict[int, set[int]] = {}
    for _ in range(rng.randint(0, 6)):
        i = rng.randrange(n)
        edges.setdefault(i, set()).add(rng.choice((i - cols, i + 1, i + cols, i - 1)))
    s = rng.randrange(n)
    limit = rng.choice((2, 10, 50, 4000))
    return rows, cols, st, work, block, edges, s, limit


def _flags(work: set[int], n: int) -> bytearray:
    out = bytearray(n)
    for i in work:
        out[i] = 1
    return out


def test_nearest_work_cell_is_the_search_cell_by_cell():
    rng = random.Random(15)
    for _ in range(500):
        rows, cols, st, work, block, edges, s, limit = _case(rng)
        target, prev, popped = _nearest_work_cell(st, s, block, edges, _flags(work, rows * cols), rows, cols, limit)
        assert (target, prev) == _search_loop(st, s, block, edges, work, rows, cols, limit)
        assert popped[0] == s and len(set(popped)) == len(popped) and set(popped) <= set(prev)


def _piece_loop(st, is_work, target, rows, cols, limit):
    """The piece as ``_free_work`` made it before (the whole bounded piece, then the tests on it)."""
    south, last = rows * cols - cols, cols - 1
    seen = {target}
    todo = [target]
    while todo and len(seen) < limit:
        i = todo.pop()
        c = i % cols
        for j, ok in ((i - cols, i >= cols), (i + 1, c != last), (i + cols, i < south), (i - 1, c != 0)):
            if ok and j not in seen and (st[j] <= PLANNED or is_work[j]):
                seen.add(j)
                todo.append(j)
    return seen


def test_piece_is_the_bounded_piece_or_none_where_it_meets_a_stop_cell():
    # ``_piece`` gives the piece the whole bounded search gave, or None exactly where that piece has a
    # cell of ``stop`` (a robot at work beside it, a goal in it: ``_free_work`` then returns None)
    rng = random.Random(21)
    stopped = whole = 0
    for _ in range(600):
        rows, cols, st, work, _, _, s, limit = _case(rng)
        n = rows * cols
        is_work = _flags(work, n)
        want = _piece_loop(st, is_work, s, rows, cols, limit)
        stop = {rng.randrange(-cols - 2, n + cols + 2) for _ in range(rng.choice((0, 1, 3, 10)))}
        if rng.random() < 0.2:
            stop.add(rng.choice(sorted(want)))  # (a cell of the piece, wherever the search meets it)
        got = _piece(st, is_work, s, rows, cols, limit, stop)
        if want & stop:
            assert got is None
            stopped += 1
        else:
            assert got == want
            whole += 1
    assert stopped > 80 and whole > 200


def test_free_memo_holds_only_where_the_search_gives_the_same_answer():
    # after random changes (most of them outside what the search read), the memo says it holds only
    # where a fresh search gives the same answer, and it does hold for changes it never read
    rng = random.Random(16)
    held = changed = 0
    for _ in range(400):
        rows, cols, st, work, block, edges, s, limit = _case(rng)
        n = rows * cols
        target, prev, popped = _nearest_work_cell(st, s, block, edges, _flags(work, n), rows, cols, limit)
        memo = _FreeMemo(None, popped, rows, cols, bytes(st), _flags(work, n), block, target, None)
        for _ in range(5):
            st2, work2, block2 = bytearray(st), set(work), set(block)
            for _ in range(rng.randint(0, 3)):
                i = rng.randrange(n)
                what = rng.randrange(3)
                if what == 0:
                    st2[i] = rng.choice(STATES)
                elif what == 1:
                    work2 ^= {i}
                else:
                    block2 ^= {i}
            fresh = _nearest_work_cell(st2, s, block2, edges, _flags(work2, n), rows, cols, limit)
            if memo.holds(bytes(st2), _flags(work2, n), block2):
                held += 1
                assert fresh[:2] == (target, prev)
            if fresh[:2] != (target, prev):
                changed += 1
    assert held > 500 and changed > 100  # both cases were tried


def _office_report(memo: bool) -> tuple[dict, int]:
    from misc_world.floorplan.mapgen import office_map
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    calls = []
    search = team._nearest_work_cell

    def counted(*a):
        calls.append(1)
        return search(*a)

    plan = office_map(60, 60, 3)
    switches.MEMO = memo
    team._nearest_work_cell = counted
    try:
        rep = run(RunConfig(plan=plan, starts=resolve_starts(plan, 12, {}), map_name=plan.name)).report
    finally:
        switches.MEMO = True
        team._nearest_work_cell = search
    return {k: v for k, v in rep.items() if "time" not in k and "second" not in k}, len(calls)


def test_a_run_with_the_memo_is_the_run_without_it():
    with_memo, searches = _office_report(True)
    without, fresh = _office_report(False)
    assert with_memo == without
    assert with_memo["complete"]
    assert searches < fresh  # the memo answered some of them


def test_free_memo_reads_its_cells_from_the_flat_states():
    # the cells a search read: those it took and their neighbours inside the grid
    st = bytes([COVERED] * 12)
    memo = _FreeMemo(None, [0, 5], 3, 4, st, bytearray(12), {5, 99}, -1, None)
    assert memo.reads.cells.tolist() == [0, 1, 4, 5, 6, 9]
    assert memo.reads.marked == [[5]]
    assert np.array_equal(memo.reads.values[0], np.full(6, COVERED, dtype=np.uint8))


def _random_ctx(rng: random.Random):
    """A robot's tick view on a random grid, with some writes of its own this tick and cells it avoids."""
    from misc_agent.planner import Planner
    from misc_agent.planner.context import _Ctx
    from misc_mapstore.protocol.lattice import Grid

    rows, cols = rng.randint(2, 20), rng.randint(2, 20)
    g = Grid(rows, cols)
    for i in range(rows * cols):
        g.data[i] = rng.choice(STATES)
    start = (rng.randrange(rows), rng.randrange(cols))
    p = Planner("1", rows, cols, start=start)
    p.cell = start
    for _ in range(rng.randint(0, 3)):
        i = rng.randrange(rows * cols)
        p.blocked_edges.add((i, rng.choice((i - cols, i + 1, i + cols, i - 1))))
    for _ in range(rng.randint(0, 2)):
        p.avoid[(rng.randrange(rows), rng.randrange(cols))] = p.tick + 5
    ctx = _Ctx(p, g, {}, frozenset())
    for _ in range(rng.randint(0, 4)):
        ctx.write((rng.randrange(rows), rng.randrange(cols)), rng.choice((PLANNED, OBSTACLE, COVERED)))
    return ctx


def test_astar_with_its_kept_costs_is_astar_with_fresh_ones(monkeypatch):
    # A* keeps one list of costs between searches (``search._costs``) and puts back what it set: the
    # same answers as a new list each time, and the list is all ``_FAR`` after every search; its known
    # free cells (the tick's shared bytes, this robot's writes, blocks and UNKNOWN goals patched in)
    # are those of a translate of the merged states
    import misc_agent.planner.search as search
    from misc_agent.gridindex import KNOWN_FREE

    rng = random.Random(17)
    seen = []
    loop = search.WorkSearch._astar_loop

    def spy(self, s, goal, goals, free, *rest):
        seen.append(bytes(free))
        return loop(self, s, goal, goals, free, *rest)

    monkeypatch.setattr(search.WorkSearch, "_astar_loop", spy)
    found = 0
    for _ in range(300):
        ctx = _random_ctx(rng)
        n = ctx.rows * ctx.cols
        goals = {rng.randrange(n) for _ in range(rng.randint(1, 5))}
        aim = min(goals)
        unknown = rng.random() < 0.3
        avoid = rng.random() < 0.5
        refused = (rng.randint(1, 3), rng.choice((4.0, 20.0, float("inf")))) if rng.random() < 0.4 else None
        kept = ctx._astar(aim, goals, avoid, unknown, refused)
        assert search._costs(n) == [search._FAR] * n
        want_free = bytearray(bytes(ctx.merged()).translate(KNOWN_FREE))
        if unknown:
            for j in goals:
                if ctx.merged()[j] == UNKNOWN:
                    want_free[j] = 1
        for j in ctx._blocked(avoid):
            if 0 <= j < n:
                want_free[j] = 0
        assert seen[-1] == bytes(want_free)
        with monkeypatch.context() as m:
            m.setattr(search, "_costs", lambda n: [search._FAR] * n)
            fresh = ctx._astar(aim, goals, avoid, unknown, refused)
        assert kept == fresh
        found += bool(kept)
    assert found > 30


def test_astar_that_meets_no_goal_meets_none_aimed_elsewhere():
    # ``_far_work`` stops after an A* that returns None (no goal reached): aimed at another goal, over
    # the same cells, A* meets none either
    rng = random.Random(18)
    tried = 0
    for _ in range(400):
        ctx = _random_ctx(rng)
        n = ctx.rows * ctx.cols
        goals = sorted({rng.randrange(n) for _ in range(rng.randint(2, 5))})
        unknown = rng.random() < 0.3
        if ctx._astar(goals[0], set(goals), False, unknown) is None:
            tried += 1
            for aim in goals[1:]:
                assert ctx._astar(aim, set(goals), False, unknown) is None
    assert tried > 50


def test_own_cells_is_someone_nearer_and_near_any_cell_by_cell():
    # the memo of ``_bfs_work`` asks ``own`` again at many cells at once: the same answers as the
    # search's own test, cell by cell (``_someone_nearer``, ``_near_any``, the owners by path)
    from misc_agent.planner.neighbourhood import _near_any, _someone_nearer
    from misc_agent.planner.search import _own_cells

    rng = random.Random(19)
    for _ in range(300):
        rows, cols = rng.randint(1, 30), rng.randint(1, 30)
        cells = np.array([rng.randrange(rows * cols) for _ in range(rng.randint(1, 20))], dtype=np.int64)
        planned = np.array([rng.random() < 0.5 for _ in cells], dtype=bool)
        start = (rng.randrange(rows), rng.randrange(cols))
        rivals = [(str(rng.randint(0, 12)), (rng.randrange(rows), rng.randrange(cols)))
                  for _ in range(rng.choice((0, 1, 3, 8)))]
        me = str(rng.randint(0, 12))
        slack = rng.choice((1.0, 1, 1.5, 0.5))
        other = bytes(rng.random() < 0.2 for _ in range(rows * cols)) if rng.random() < 0.3 else None
        goals = [(rng.randrange(rows), rng.randrange(cols)) for _ in range(rng.choice((0, 1, 4)))]
        reserve = rng.choice((0, 1, 2, 4))
        want = [not (rivals and _someone_nearer(divmod(j, cols), start, rivals, me, slack))
                and not (other is not None and other[j])
                and not (bool(pl) and goals and _near_any(divmod(j, cols), goals, reserve))
                for j, pl in zip(cells.tolist(), planned.tolist(), strict=True)]
        got = _own_cells(cells, planned, start, rivals, me, slack, other, goals, reserve, cols)
        assert got.tolist() == want


def test_nearest_work_with_its_memo_is_nearest_work_without(monkeypatch):
    # a robot's tick views on random grids, looked at again after random changes (cells, rivals, goals,
    # robots, blocks): ``_bfs_work`` with its memo gives what a fresh search gives
    import misc_agent.planner.search as search
    from misc_agent.planner.context import _Ctx
    from misc_mapstore.protocol.messages import Announce

    rng = random.Random(20)
    hits = 0
    loop = search.WorkSearch._bfs_loop

    def counted(self, *a):
        counted.n += 1
        return loop(self, *a)

    counted.n = 0
    monkeypatch.setattr(search.WorkSearch, "_bfs_loop", counted)
    for _ in range(150):
        ctx = _random_ctx(rng)
        p, g = ctx.p, ctx.grid
        rows, cols = ctx.rows, ctx.cols
        others = {}
        for _ in range(rng.randint(0, 3)):
            rid = str(rng.randint(2, 9))
            cell = (rng.randrange(rows), rng.randrange(cols))
            goal = (rng.randrange(rows), rng.randrange(cols)) if rng.random() < 0.3 else None
            others[rid] = Announce(rid, cell, cell, None, 0, rng.choice(("online", "waiting")), False, goal)
        limit = rng.choice((1, 3, 10, 40))
        for _ in range(4):
            yield_work, avoid = rng.random() < 0.7, rng.random() < 0.3
            ctx = _Ctx(p, g, others, frozenset())
            before = counted.n
            got = ctx._bfs_work(yield_work, avoid, limit)
            got_depth = ctx._bfs_depth
            if counted.n == before:
                hits += 1
            switches.MEMO = False
            try:
                fresh = _Ctx(p, g, others, frozenset())
                want = fresh._bfs_work(yield_work, avoid, limit)
            finally:
                switches.MEMO = True
            assert got == want
            if not got[1]:
                assert got_depth == fresh._bfs_depth
            # something changes, or not
            what = rng.randrange(4)
            if what == 0:
                g.data[rng.randrange(rows * cols)] = rng.choice(STATES)
            elif what == 1 and others:
                rid = rng.choice(sorted(others))
                cell = (rng.randrange(rows), rng.randrange(cols))
                others[rid] = Announce(rid, cell, cell, None, 0, others[rid].phase, False, others[rid].goal)
    assert hits > 50
