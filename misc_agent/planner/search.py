"""The searches of one tick's view (``_Ctx``'s ``WorkSearch`` part): shortest paths over known free
cells, the nearest work (breadth-first, bounded, then A* to far work), whether any work is left, and
who owns which work by path (``yield_by="path"``: a multi-source search, a level at a time)."""

from __future__ import annotations

import heapq
import threading
from collections import deque
from collections.abc import Callable

import numpy as np

import misc_agent.planner.switches as switches
from misc_agent.gridindex import KNOWN_FREE, covered_components, flat_isin, frontier_mask, nearest, work_cells
from misc_agent.planner.memo import Reads, read_cells
from misc_agent.planner.neighbourhood import RivalIndex, _near_any
from misc_mapstore.protocol.cells import STEPS, Cell, robot_order
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN


class WorkSearch:
    """The searches of ``_Ctx`` (its state is ``_Ctx``'s)."""

    __slots__ = ()

    def path_owner(self) -> dict[int, int]:
        """``yield_by="path"``: which robot is nearest to each known cell by a shortest path over the
        shared map's known free cells (this robot, the robots at work and their trip goals; ties to
        the source met first, sources in id order).  Only shared data (the grid as it stood at the
        start of the tick and the announcements), so every robot computes the same owners.
        (flat index -> robot order; the searches use :meth:`path_split`'s arrays.)"""
        own, _, labels = self.path_split()
        idx = np.flatnonzero(own >= 0)
        return dict(zip(idx.tolist(), [labels[k] for k in own[idx].tolist()], strict=True))

    def path_split(self) -> tuple[np.ndarray, np.ndarray, list]:
        """:meth:`path_owner` as whole-grid arrays, memoised per tick: (source number of each cell,
        -1 where none reaches it; distance to it; the sources' labels, robot orders)."""
        split = self._owner
        if split is None:
            cols, rows = self.cols, self.rows
            src = sorted([(robot_order(self._me), self.p.cell)] +
                         [(robot_order(rid), pos) for rid, pos in self.rivals()])
            split = self._owner = self._walk([(o, r * cols + c) for o, (r, c) in src
                                              if 0 <= r < rows and 0 <= c < cols])
        return split

    def not_mine(self) -> bytes:
        """Per flat index, 1 where :meth:`path_split` gives the cell to another robot (a cell no
        source reaches is not another's): bytes, for the cell-by-cell search."""
        m = self._not_mine
        if m is None:
            own, _, labels = self.path_split()
            mine = robot_order(self._me)
            other = np.array([lab != mine for lab in labels] + [False], dtype=np.uint8)
            m = self._not_mine = other[own].tobytes()  # (own -1: the last entry, False)
        return m

    def path_from_me(self) -> np.ndarray:
        """Shortest-path distances from this robot over the same cells as :meth:`path_owner`
        (whole grid, -1 where it is not reached)."""
        r, c = self.p.cell
        return self._walk([(0, r * self.cols + c)])[1]

    def _walk(self, sources: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray, list]:
        """Breadth-first from ``sources`` ((label, flat index), in order) over cells the shared grid
        does not know blocked; UNKNOWN cells are reached, not walked through.  Whole-grid arrays:
        the source number of the first source to reach each cell (-1: none), its distance (-1), and
        the sources' labels.  Level by level with numpy (``_walk_levels``): the same as a first-in
        first-out search cell by cell (``tests/agent/test_planner_team.py`` checks it against one)."""
        own, dist, labels, idx = _walk_levels(self.data, self.rows, self.cols, sources)
        n = self.rows * self.cols
        o = np.full(n, -1, dtype=np.int64)
        d = np.full(n, -1, dtype=np.int64)
        o[idx] = own
        d[idx] = dist
        return o, d, labels

    def path_to(self, goals: set[Cell], *, avoid_robots: bool = False) -> list[Cell] | None:
        """Shortest path (the cells after the robot's own) over known free cells to any goal."""
        start = self.p.cell
        if start in goals:
            return []
        cols, rows = self.cols, self.rows
        s = start[0] * cols + start[1]
        goal_idx = {g[0] * cols + g[1] for g in goals}
        block = self._blocked(avoid_robots)
        edges = self.p.edges_from()  # i -> the cells j with a wall felt between i and j
        st = self.merged()
        south, last = rows * cols - cols, cols - 1  # i < south: not on the last row
        prev = {s: -1}
        q = deque([s])
        popleft, append = q.popleft, q.append
        while q:
            i = popleft()
            c = i % cols
            ei = edges.get(i) if edges else None
            for j, ok in ((i - cols, i >= cols), (i + 1, c != last), (i + cols, i < south), (i - 1, c != 0)):
                if not ok or j in prev or j in block or (ei is not None and j in ei):
                    continue
                if j in goal_idx:
                    prev[j] = i
                    return self._unwind(prev, j)
                v = st[j]
                if v in (COVERED, PLANNED):
                    prev[j] = i
                    append(j)
        return None

    def _unwind(self, prev: dict[int, int], j: int) -> list[Cell]:
        out = []
        cols = self.cols
        while prev[j] != -1:
            out.append(divmod(j, cols))
            j = prev[j]
        out.reverse()
        return out

    # a breadth-first search explores at most this many cells before the far search takes over
    SEARCH_LIMIT = 4000

    def nearest_work(self, yield_work: bool, *, avoid_robots: bool = False,
                     refused: tuple[int, float] | None = None) -> tuple[list[Cell], str] | None:
        """The nearest PLANNED cell (or, when there is none, the nearest frontier) by a shortest path
        over known free cells.  Work nearer to another robot at work is left to it.

        Breadth-first up to ``SEARCH_LIMIT`` cells (exact); beyond that, whole-grid numpy passes pick
        the candidates by distance and A* finds the way (a large covered map is never walked cell by
        cell in Python).  ``refused=(k, limit)``: the caller refuses a way of n cells with
        n * k > limit, so None may be returned instead of one (the far search is not made when the
        breadth-first search proved every PLANNED cell of its own that far: the ways the far search
        finds then end at one)."""
        if not self.work_exists():
            return None
        quick = self.own_work_bound(yield_work) == float("inf")
        if quick and not switches.CHECK:
            return None
        found, exhausted = self._bfs_work(yield_work, avoid_robots, self.SEARCH_LIMIT)
        if found is None and not exhausted:
            if refused is not None and (self._bfs_depth + 1) * refused[0] > refused[1] and \
                    self.p.yield_by == "manhattan" and self._candidates("planned", yield_work).size:
                if not switches.CHECK:
                    return None
                far = self.nearest_work(yield_work, avoid_robots=avoid_robots)
                if far is not None and not len(far[0]) * refused[0] > refused[1]:
                    raise AssertionError(f"far search skipped, yet it finds a way of {len(far[0])}")
                return None
            found, certain = self._far_work(yield_work, avoid_robots,
                                            refused if self.p.yield_by == "manhattan" else None)
            if refused is not None and found is None and certain and switches.CHECK:
                far = self.nearest_work(yield_work, avoid_robots=avoid_robots)
                if far is not None and not len(far[0]) * refused[0] > refused[1]:
                    raise AssertionError(f"A* gave up, yet the far search finds a way of {len(far[0])}")
            if found is None and not certain:
                found, _ = self._bfs_work(yield_work, avoid_robots, None)  # A* found no way: search it all
        if quick and found is not None:
            raise AssertionError(f"own_work_bound said none, yet work was found: {found}")
        return found

    def _bfs_work(self, yield_work: bool, avoid_robots: bool, limit: int | None):
        p = self.p
        start = p.cell
        cols, rows = self.cols, self.rows
        s = start[0] * cols + start[1]
        block = self._blocked(avoid_robots)
        edges = self.p.edges_from()  # i -> the cells j with a wall felt between i and j
        occupied = {c[0] * cols + c[1] for c in self.robot_cells}
        rivals = self.rivals() if yield_work else []
        other = None
        if rivals and p.yield_by == "path":
            other = self.not_mine()  # 1: another robot's by path
            rivals = []
        reserve = p.reserve_radius
        slack = p.yield_slack
        goals = self.goals if (yield_work and reserve > 0) else []
        me = p.robot
        st = self.merged()
        # the same search as the last one with these arguments where nothing it read changed (``_BfsMemo``)
        key = (s, limit, yield_work, avoid_robots, id(p.blocked_edges), len(p.blocked_edges))
        memo = p._bfs_memo.get(key[1:4]) if limit is not None and switches.MEMO else None
        if memo is not None and memo.key == key and memo.holds(st, block, occupied, start, rivals, me, slack,
                                                               other, goals, reserve, cols):
            if not memo.exhausted:
                self._bfs_depth = memo.depth
            found = memo.found
            return (None if found is None else (list(found[0]), found[1])), memo.exhausted
        nearer = RivalIndex(rivals, me, start, slack).nearer if rivals else None  # ``_someone_nearer``
        asked: list[int] = []  # the cells ``own`` was asked about, in order
        answers: list[bool] = []
        planned: list[bool] = []

        def own(j: int, is_planned: bool) -> bool:
            """May work at ``j`` be this robot's (no rival nearer, not another's by path, not at a goal)?"""
            cell = divmod(j, cols)
            out = not (nearer is not None and nearer(cell)) \
                and not (other is not None and other[j]) \
                and not (is_planned and goals and _near_any(cell, goals, reserve))
            asked.append(j)
            answers.append(out)
            planned.append(is_planned)
            return out

        found, exhausted, popped = self._bfs_loop(s, block, edges, occupied, st, limit, own)
        if limit is not None:
            p._bfs_memo[key[1:4]] = _BfsMemo(key, read_cells(popped, rows, cols), st, block, occupied,
                                             asked, answers, planned, found, exhausted, self._bfs_depth)
        return found, exhausted

    def _bfs_loop(self, s, block, edges, occupied, st, limit, own):
        """``_bfs_work``'s search proper: (found, exhausted, the cells taken from its queue)."""
        cols, rows = self.cols, self.rows
        south, last = rows * cols - cols, cols - 1  # i < south: not on the last row
        prev = {s: -1}
        q = [s]  # (a list read from ``head``: the cells taken are ``q[:head]``)
        head = 0
        frontier_goal = None
        budget = limit if limit is not None else -1
        i = s
        while head < len(q):
            if budget == 0:
                if frontier_goal is not None:
                    break
                # every cell nearer than the last one taken was taken: all work of its own is farther
                self._bfs_depth = len(self._unwind(prev, i))
                return None, False, q[:head]
            budget -= 1
            i = q[head]
            head += 1
            c = i % cols
            ei = edges.get(i) if edges else None
            for j, ok in ((i - cols, i >= cols), (i + 1, c != last), (i + cols, i < south), (i - 1, c != 0)):
                if not ok or j in prev or j in block or (ei is not None and j in ei):
                    continue
                v = st[j]
                if v == OBSTACLE:
                    continue
                prev[j] = i
                if v == PLANNED:
                    if j not in occupied and own(j, True):
                        return (self._unwind(prev, j), "planned"), True, q[:head]
                    q.append(j)
                elif v == UNKNOWN:
                    # a frontier: unknown next to a covered cell (not next to someone's plan), and
                    # not nearer to another robot at work
                    if frontier_goal is None and j not in occupied and st[i] == COVERED and own(j, False):
                        frontier_goal = j
                    elif j != frontier_goal:
                        del prev[j]  # may still be reached from a covered cell
                else:
                    q.append(j)
        if frontier_goal is not None:
            return (self._unwind(prev, frontier_goal), "frontier"), True, q[:head]
        return None, True, q[:head]

    def own_work_bound(self, yield_work: bool) -> float:
        """A lower bound on the length of any way ``nearest_work(yield_work)`` can return this tick:
        the Manhattan distance to the nearest work cell that may be this robot's (``inf``: none
        may be, ``nearest_work`` returns None).  Those cells are the map's work cells (``gridindex``,
        shared by the robots of a tick: PLANNED cells and frontiers), this tick's own PLANNED writes
        and the unknown cells next to the robot's own cell; with ``yield_work`` (Manhattan) the
        cells nearer to a rival than to this robot go (the searches' yield rule leaves more out:
        ties to a lower id, cells near a goal, cells of robots)."""
        bound = self._bound
        if bound is not None and bound[0] == yield_work:
            return bound[1]
        slack = self.p.yield_slack
        sets = []
        if yield_work and self.p.yield_by == "manhattan" and self.active_pos and slack > 0:
            # the rivals (``rivals``): the robots at work and, with ``yield_goals``, their goals
            sets.append(tuple(pos for _, pos in self.active_by_order()))
            if self.p.yield_goals and self.goals:
                sets.append(tuple(pos for _, pos in self.goals_by_order()))
        w = work_cells(self.grid)
        r0, c0 = self.p.cell
        rows, cols = self.rows, self.cols
        extra = [i for i, v in self.pending.items() if v == PLANNED]
        st = self.merged()
        for dr, dc in STEPS:
            r, c = r0 + dr, c0 + dc
            if 0 <= r < rows and 0 <= c < cols and st[r * cols + c] == UNKNOWN:
                extra.append(r * cols + c)
        er, ec = np.divmod(np.array(extra, dtype=np.int64), cols)
        out = float("inf")
        # (``yield_by="path"``) the cells another robot is nearer to by path go, as in ``_bfs_work``
        other = np.frombuffer(self.not_mine(), dtype=np.uint8) \
            if yield_work and self.p.yield_by == "path" and self.rivals() else None
        for rr, cc, near in ((w.rr, w.cc, w.nearest), (er, ec, None)):
            if other is not None and rr.size:
                keep = other[rr * cols + cc] == 0
                rr, cc, near = rr[keep], cc[keep], None
            if not rr.size:
                continue
            dme = np.abs(rr - r0) + np.abs(cc - c0)
            if sets:
                dist = None
                for pts in sets:
                    d = near(pts)[0] if near is not None else nearest(rr, cc, pts)[0]
                    dist = d if dist is None else np.minimum(dist, d)
                dme = dme[dist * slack >= dme]
            if dme.size:
                out = min(out, float(dme.min()))
        self._bound = (yield_work, out)
        return out

    def _candidates(self, kind: str, yield_work: bool) -> np.ndarray:
        """Flat indices of PLANNED cells (or frontier cells) no other robot is nearer to, nearest first.

        From the shared work cells of ``gridindex`` (and the nearest rival of each, memoised per
        tick), with this tick's writes, the robots, bodies and felt cells applied: the same cells as
        the whole-grid masks and the pass per rival of ``_candidates_loop``, in the same order."""
        slack = self.p.yield_slack
        if not slack > 0:
            return self._candidates_loop(kind, yield_work)
        cols, pending = self.cols, self.pending
        w = work_cells(self.grid)
        planned = kind == "planned"
        pos = np.flatnonzero(w.planned if planned else ~w.planned)  # positions in w's arrays
        drop = {i for i, v in pending.items() if v != PLANNED} if planned else set(pending)
        for c in self.robot_cells | self.permanent | self.felt_robots():
            if self.in_bounds(c):
                drop.add(c[0] * cols + c[1])
        if drop and pos.size:
            pos = pos[~flat_isin(w.idx[pos], np.fromiter(drop, dtype=np.int64, count=len(drop)),
                                 self.grid.rows * self.grid.cols)]
        # PLANNED writes of this tick (on UNKNOWN cells: never among the grid's PLANNED cells)
        add = np.array([i for i, v in pending.items() if v == PLANNED and i not in drop] if planned else [],
                       dtype=np.int64)
        idx = np.concatenate((w.idx[pos], add))
        if idx.size == 0:
            return idx
        rr, cc = np.concatenate((w.rr[pos], add // cols)), np.concatenate((w.cc[pos], add % cols))
        r0, c0 = self.p.cell
        dme = np.abs(rr - r0) + np.abs(cc - c0)
        if yield_work and self.p.yield_by == "path" and self.rivals():
            # nearer by path (``_bfs_work``): the cells another robot is nearer to go
            keep = np.frombuffer(self.not_mine(), dtype=np.uint8)[idx] == 0
            if self.p.reserve_radius > 0 and self.goals:
                gr, gc = idx // cols, idx % cols
                for r, c in self.goals:
                    keep &= (np.abs(gr - r) + np.abs(gc - c)) > self.p.reserve_radius
            idx, dme = idx[keep], dme[keep]
        elif yield_work and self.active_pos:
            ar, ac = add // cols, add % cols

            def near(points):
                d, k = w.nearest(points)
                if not add.size:
                    return d[pos], k[pos]
                da, ka = nearest(ar, ac, points)
                return np.concatenate((d[pos], da)), np.concatenate((k[pos], ka))

            dr, best, mine = self.nearest_rival(near)
            dr = dr * slack
            keep = ~((dr < dme) | ((dr == dme) & (best < mine)))
            if self.p.reserve_radius > 0 and self.goals:
                keep &= near(tuple(g for _, g in self.goals_by_order()))[0] > self.p.reserve_radius
            idx, dme = idx[keep], dme[keep]
        return idx[np.lexsort((idx, dme))]

    def _candidates_loop(self, kind: str, yield_work: bool) -> np.ndarray:
        """``_candidates`` by whole-grid masks and a pass per rival (for a ``yield_slack`` not above 0)."""
        mask = (self.grid.array == PLANNED) if kind == "planned" else self._frontier_mask()
        if self.pending:
            flat_mask = mask.reshape(-1)
            for i, v in self.pending.items():
                flat_mask[i] = (v == PLANNED) if kind == "planned" else False
        for c in self.robot_cells | self.permanent | self.felt_robots():
            if self.in_bounds(c):
                mask[c] = False
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return idx
        r0, c0 = self.p.cell
        rr, cc = np.divmod(idx, self.cols)
        dme = np.abs(rr - r0) + np.abs(cc - c0)
        if yield_work and self.active_pos:
            keep = np.ones(idx.size, dtype=bool)
            mine = robot_order(self.p.robot)
            slack = self.p.yield_slack
            for rid, (pr, pc) in self.rivals():
                dr = (np.abs(rr - pr) + np.abs(cc - pc)) * slack
                keep &= ~((dr < dme) | ((dr == dme) & (robot_order(rid) < mine)))
            if self.p.reserve_radius > 0:
                for gr, gc in self.goals:
                    keep &= (np.abs(rr - gr) + np.abs(cc - gc)) > self.p.reserve_radius
            idx, dme = idx[keep], dme[keep]
        return idx[np.argsort(dme, kind="stable")]

    def _far_work(self, yield_work: bool, avoid_robots: bool, refused: tuple[int, float] | None = None):
        """(goal, certain): ``certain`` is False when candidates exist but A* found no way to them.
        ``refused`` (``nearest_work``): (None, True) when the way the first A* would find is refused
        (it gave up, and a goal is known to be reachable: it would find one)."""
        for kind in ("planned", "frontier"):
            cand = self._candidates(kind, yield_work)
            if cand.size == 0:
                continue
            goals = {int(i) for i in cand[:64]}
            for attempt in range(min(3, cand.size)):
                # (given up with a goal not known to be reachable: the search goes on without the cap,
                # the same search as one made again without it, from where it stood)
                path = self._astar(int(cand[attempt]), goals, avoid_robots, kind == "frontier",
                                   refused if attempt == 0 and kind == "planned" else None,
                                   lambda goals=goals: self._reachable(goals, avoid_robots))
                if path is False:
                    return None, True
                if path:
                    return (path, kind), True
                if path is None:
                    # it walked every cell it can reach and met none of ``goals``: the next attempts
                    # (the same cells and goals, another cell to aim at) meet none either
                    break
            return None, False
        return None, True

    def _reachable(self, goals: set[int], avoid_robots: bool) -> bool:
        """Is some PLANNED cell of ``goals`` known to be reachable over known free cells?  True when one
        is next to the shared index's covered component of the robot's cell (``gridindex``), with no
        cell it avoids in that component, no wall it felt between two of its cells or towards that
        goal (then the component is connected for this robot too).  False: not known."""
        data = self.data
        cols = self.cols
        s = self.p.cell[0] * cols + self.p.cell[1]
        block = self._blocked(avoid_robots)
        if data[s] != COVERED or s in block:
            return False
        comp = covered_components(self.grid)
        find = comp.find
        root = find(s)
        n = len(data)
        for x in block:
            if 0 <= x < n and data[x] == COVERED and find(x) == root:
                return False
        edges = self.p.blocked_edges
        if edges:
            ei, ej = self.p.edge_arrays()
            both = np.frombuffer(data, dtype=np.uint8)[ei] == COVERED
            for i, j in zip(ei[both].tolist(), ej[both].tolist(), strict=True):
                if data[j] == COVERED and find(i) == root:
                    return False  # a wall felt inside the component
        st = self.merged()
        last = cols - 1
        for x in sorted(goals):
            if st[x] != PLANNED or x in block:
                continue
            c = x % cols
            for z, ok in ((x - cols, x >= cols), (x + 1, c != last), (x + cols, x < n - cols), (x - 1, c != 0)):
                if ok and data[z] == COVERED and find(z) == root and (z, x) not in edges:
                    return True
        return False

    def _astar(self, goal: int, goals: set[int], avoid_robots: bool, unknown_goal: bool,
               refused: tuple[int, float] | None = None,
               give_up: Callable[[], bool] | None = None) -> list[Cell] | None | bool:
        """A* over known free cells from the robot to ``goal`` (stopping early at any of ``goals``).
        ``refused=(k, limit)``: False (given up) once every way to a goal still to be found has n
        cells with n * k > limit (A* pops f = g + h in order, h consistent: a goal x not popped yet
        has g(x) >= f - h(x), h(x) its Manhattan distance to ``goal``).  With ``give_up``, False only
        where ``give_up()`` says so at that point; else the search goes on without the cap (and
        returns what the same search without ``refused`` returns: the pops before are the same).

        Entries (f, g, cell) are unique, so the heap pops them in one order whatever the order of
        the pushes: the four neighbours are written out, the cells that may be entered are one byte
        string (known free, or an UNKNOWN goal; not blocked) and g is a list."""
        cols, rows = self.cols, self.rows
        s = self.p.cell[0] * cols + self.p.cell[1]
        block = self._blocked(avoid_robots)
        edges = self.p.edges_from()  # i -> the cells j with a wall felt between i and j
        st = self.merged()
        n = rows * cols
        free = work_cells(self.grid).free()  # 1: COVERED or PLANNED (shared by the robots of a tick)
        if block or unknown_goal or self.pending:
            free = bytearray(free)
            for j in self.pending:  # this tick's writes (``merged``)
                free[j] = KNOWN_FREE[st[j]]
            if unknown_goal:
                for j in goals:
                    if st[j] == UNKNOWN:
                        free[j] = 1
            for j in block:
                if 0 <= j < n:
                    free[j] = 0
        prev = {s: -1}
        g = _costs(n)  # (every cell it sets is a key of ``prev``: put back on the way out)
        g[s] = 0
        try:
            return self._astar_loop(s, goal, goals, free, edges, prev, g, refused, give_up)
        finally:
            for j in prev:
                g[j] = _FAR

    def _astar_loop(self, s, goal, goals, free, edges, prev, g, refused, give_up=None):
        """``_astar``'s search proper, from ``s`` with ``prev`` and the costs ``g`` set for it."""
        cols, rows = self.cols, self.rows
        n = rows * cols
        gr, gc = divmod(goal, cols)
        south, last = n - cols, cols - 1  # i < south: not on the last row
        # a heap entry (f, g, i) as one int ((f * B + g) * B + i): the same order, cheaper to compare
        bits = n.bit_length() + 1
        mask = (1 << bits) - 1
        sr, sc = divmod(s, cols)
        heap = [(abs(sr - gr) + abs(sc - gc)) << (2 * bits) | s]
        pop, push = heapq.heappop, heapq.heappush
        f_cap = float("inf")  # a popped f above it (checked exactly then): give up
        if refused is not None:
            k, limit = refused
            hmax = max(abs(x // cols - gr) + abs(x % cols - gc) for x in goals)
            if k > 0 and limit < float("inf"):
                f_cap = hmax + limit / k - 1
        sh = 2 * bits
        while heap:
            e = pop(heap)
            i = e & mask
            gi = (e >> bits) & mask
            if i in goals and i != s:
                return self._unwind(prev, i)
            if (e >> sh) > f_cap and ((e >> sh) - hmax) * k > limit:
                if give_up is None or give_up():
                    return False
                f_cap = float("inf")  # (and ``e`` is taken as the search without the cap takes it)
            if gi > g[i]:
                continue
            nj = gi + 1
            ei = edges.get(i) if edges else None
            ir, ic = divmod(i, cols)
            dr, dc = ir - gr, ic - gc
            if i >= cols:
                j = i - cols
                if free[j] and nj < g[j] and (ei is None or j not in ei):
                    g[j] = nj
                    prev[j] = i
                    push(heap, ((nj + abs(dr - 1) + abs(dc)) << bits | nj) << bits | j)
            if ic != last:
                j = i + 1
                if free[j] and nj < g[j] and (ei is None or j not in ei):
                    g[j] = nj
                    prev[j] = i
                    push(heap, ((nj + abs(dr) + abs(dc + 1)) << bits | nj) << bits | j)
            if i < south:
                j = i + cols
                if free[j] and nj < g[j] and (ei is None or j not in ei):
                    g[j] = nj
                    prev[j] = i
                    push(heap, ((nj + abs(dr + 1) + abs(dc)) << bits | nj) << bits | j)
            if ic:
                j = i - 1
                if free[j] and nj < g[j] and (ei is None or j not in ei):
                    g[j] = nj
                    prev[j] = i
                    push(heap, ((nj + abs(dr) + abs(dc - 1)) << bits | nj) << bits | j)
        return None

    def any_work_left(self) -> bool:
        """Is any work reachable at all, whoever is nearer and whatever robots stand in the way?"""
        if not self.work_exists():
            return False
        p = self.p
        cols, rows = self.cols, self.rows
        s = p.cell[0] * cols + p.cell[1]
        # not the cells it avoids for a while (a robot waiting in its way): work behind one is work left,
        # the robot waits rather than ends (before, it ended 'done', and the work was lost if the robots
        # beyond failed later)
        block = self._blocked(False, avoided=False)
        quick = self._work_reached(s, block)
        if quick is not None and not switches.CHECK:
            return quick
        edges = self.p.edges_from()  # i -> the cells j with a wall felt between i and j
        st = self.merged()
        south, last = rows * cols - cols, cols - 1  # i < south: not on the last row
        # best-first towards the nearest uncovered cell (Manhattan): it explores the same cells by the
        # same rule as a breadth-first search, so it gives the same answer (any order that exhausts the
        # covered region does), after far fewer cells when work is far across a covered area
        a = self.grid.array
        idx = np.flatnonzero(a.reshape(-1) <= PLANNED)
        if idx.size:
            rr, cc = np.divmod(idx, cols)
            k = int(np.argmin(np.abs(rr - p.cell[0]) + np.abs(cc - p.cell[1])))
            tr, tc = int(rr[k]), int(cc[k])
        else:
            tr, tc = p.cell
        seen = {s}
        heap = [(0, s)]
        pop, push = heapq.heappop, heapq.heappush
        add = seen.add
        while heap:
            i = pop(heap)[1]
            c = i % cols
            ei = edges.get(i) if edges else None
            for j, ok in ((i - cols, i >= cols), (i + 1, c != last), (i + cols, i < south), (i - 1, c != 0)):
                if not ok or j in seen or j in block or (ei is not None and j in ei):
                    continue
                add(j)
                v = st[j]
                if v in (PLANNED, UNKNOWN):  # (UNKNOWN: next to a covered or planned cell, a frontier)
                    if quick is False:
                        raise AssertionError("_work_reached said no work, the search found some")
                    return True
                if v == COVERED:
                    jr, jc = divmod(j, cols)
                    push(heap, (abs(jr - tr) + abs(jc - tc), j))
        if quick:
            raise AssertionError("_work_reached said work, the search found none")
        return False

    def _work_reached(self, s: int, block: set[int]) -> bool | None:
        """``any_work_left`` from the shared index of covered components (``gridindex``), when nothing
        of this robot's own touches the component of its cell: a body or cell it avoids (``block``),
        a wall it felt between two cells the search could cross, a cell this tick's writes raised.
        The search explores exactly that component then, and finds work iff work borders it.  None:
        something does touch it (the search decides)."""
        data = self.data
        if data[s] != COVERED or s in block:
            return None
        comp = covered_components(self.grid)
        find = comp.find
        root = find(s)
        cols, n = self.cols, len(data)
        last = cols - 1

        def near(x: int) -> bool:  # in the component, or next to it
            if data[x] == COVERED and find(x) == root:
                return True
            c = x % cols
            for j, ok in ((x - cols, x >= cols), (x + 1, c != last), (x + cols, x < n - cols), (x - 1, c != 0)):
                if ok and data[j] == COVERED and find(j) == root:
                    return True
            return False

        for x in block:
            if 0 <= x < n and near(x):  # (a flat index outside the grid never matches a cell)
                return None
        for x, v in self.pending.items():
            if v != PLANNED and near(x):  # a PLANNED write keeps an UNKNOWN cell work
                return None
        if self.p.blocked_edges:
            ei, ej = self.p.edge_arrays()
            st = np.frombuffer(self.merged(), dtype=np.uint8)
            for k in np.flatnonzero(st[ej] != OBSTACLE).tolist():
                i = int(ei[k])
                if data[i] == COVERED and find(i) == root:
                    return None
        return comp.count[root] > 0

    def work_left(self) -> float:
        """The work cells in sight: PLANNED cells and the UNKNOWN cells next to a known free one (an
        unknown cell deep inside a wall or outside the floor is no work; the whole-grid count of
        UNKNOWN cells counted those and priced late trips as worth it).  Of the grid alone: memoised
        with its work cells (``gridindex.WorkCells.in_sight``)."""
        return work_cells(self.grid).in_sight()

    def work_exists(self) -> bool:
        """Is there any PLANNED cell or frontier in the whole map?  (Whole-grid numpy passes, far
        cheaper than a search over a large covered map, e.g. once coverage is complete.)"""
        if self._work is None:
            if PLANNED in self.pending.values() or self.data.count(PLANNED):
                self._work = True
            else:
                frontier = self._frontier_mask()
                for i, v in self.pending.items():
                    if v != UNKNOWN:
                        frontier.flat[i] = False
                self._work = bool(frontier.any())
        return self._work

    def _frontier_mask(self) -> np.ndarray:
        """UNKNOWN cells 4-adjacent to a COVERED one, over the whole grid (a new array)."""
        return frontier_mask(self.grid.array)


class _BfsMemo:
    """The last bounded ``_bfs_work`` search of a robot with some arguments, and what it read: the
    states of the cells it took and their neighbours, which of those were blocked or robots
    (``memo.Reads``), the walls felt (``key``, with the start: ``blocked_edges`` only ever grows), and
    the answers of ``own`` (rivals, goals, owners by path) at the cells it asked about.  Where all of
    those are the same, the search gives the same answer: a robot waiting in a covered area looks again
    every few ticks while the robots at work move about far away."""

    __slots__ = ("key", "reads", "asked", "answers", "planned", "found", "exhausted", "depth")

    def __init__(self, key, cells, st, block, occupied, asked, answers, planned, found, exhausted, depth):
        self.key = key
        self.reads = Reads(cells, (st,), (block, occupied))
        self.asked = np.array(asked, dtype=np.int64)
        self.answers = np.array(answers, dtype=bool)
        self.planned = np.array(planned, dtype=bool)
        self.found = None if found is None else (tuple(found[0]), found[1])
        self.exhausted = exhausted
        self.depth = depth

    def holds(self, st, block, occupied, start, rivals, me, slack, other, goals, reserve, cols) -> bool:
        """Does the search read the same now (its ``key`` already compared)?"""
        if not self.reads.holds((st,), (block, occupied)):
            return False
        if not self.asked.size:
            return True
        return bool(np.array_equal(_own_cells(self.asked, self.planned, start, rivals, me, slack, other, goals,
                                              reserve, cols), self.answers))


def _own_cells(cells: np.ndarray, planned: np.ndarray, start: Cell, rivals, me: str, slack: float, other,
               goals, reserve: int, cols: int) -> np.ndarray:
    """``_bfs_work``'s ``own`` at many cells (flat indices; ``planned``: each one asked as a PLANNED cell)
    at once: no rival nearer (``_someone_nearer``: Manhattan distance times ``slack``, ties to the lower
    id), not another's by path (``other``), a PLANNED cell not within ``reserve`` of a goal."""
    rr, cc = np.divmod(cells, cols)
    ok = np.ones(cells.size, dtype=bool)
    if rivals:
        pr = np.array([pos[0] for _, pos in rivals], dtype=np.int64)
        pc = np.array([pos[1] for _, pos in rivals], dtype=np.int64)
        lower = np.array([robot_order(rid) < robot_order(me) for rid, _ in rivals], dtype=bool)
        mine = (np.abs(start[0] - rr) + np.abs(start[1] - cc))[:, None]
        dm = (np.abs(pr - rr[:, None]) + np.abs(pc - cc[:, None])) * slack
        ok &= ~((dm < mine) | ((dm == mine) & lower)).any(axis=1)
    if other is not None:
        ok &= np.frombuffer(other, dtype=np.uint8)[cells] == 0
    if goals:
        gr = np.array([g[0] for g in goals], dtype=np.int64)
        gc = np.array([g[1] for g in goals], dtype=np.int64)
        near = ((np.abs(gr - rr[:, None]) + np.abs(gc - cc[:, None])) <= reserve).any(axis=1)
        ok &= ~(planned & near)
    return ok


_FAR = 1 << 60  # A*'s cost of a cell not reached yet
_COSTS = threading.local()


def _costs(n: int) -> list[int]:
    """A*'s list of costs for a grid of ``n`` cells, every one ``_FAR``, kept between searches (one
    per thread): ``[_FAR] * n`` took longer than most searches on a 1000 x 1000 grid.  The search puts
    back every cost it set."""
    g = getattr(_COSTS, "g", None)
    if g is None or len(g) != n:
        g = _COSTS.g = [_FAR] * n
    return g


def _walk_levels(data, rows: int, cols: int, sources):
    """``_Ctx._walk`` level by level: a breadth-first search from ``sources`` ((label, flat index), in
    order) over the cells ``data`` (flat states) does not know blocked, UNKNOWN cells reached but not
    walked through.  Each level's cells are in the order a first-in first-out search meets them (the
    previous level's cells in order, each one's neighbours north, east, south, west; the first to
    reach a cell labels it), so labels and distances are those of the search cell by cell.
    (source number of each cell reached, distance, labels, flat indices of the cells reached, in the
    order reached)."""
    pc = cols + 2  # a border of OBSTACLE round the grid: no bounds tests
    st = np.full((rows + 2, pc), OBSTACLE, dtype=np.uint8)
    st[1:-1, 1:-1] = np.frombuffer(data, dtype=np.uint8).reshape(rows, cols)
    st = st.reshape(-1)
    own = np.full(st.size, -1, dtype=np.int64)
    seen = st == OBSTACLE  # blocked, or reached
    labels, front = [], []
    for o, i in sources:
        j = (i // cols + 1) * pc + i % cols + 1
        if own[j] < 0:
            own[j] = len(labels)
            labels.append(o)
            front.append(j)
    front = np.array(front, dtype=np.int64)
    seen[front] = True
    steps = np.array((-pc, 1, pc, -1), dtype=np.int64)  # north, east, south, west
    slot = np.empty(st.size, dtype=np.int64)
    walk = st != UNKNOWN  # a frontier: reached, not walked through
    count = np.arange(4 * st.size, dtype=np.int64)
    reached, sizes = [front], [front.size]
    while True:
        grow = front[walk[front]]
        if not grow.size:
            break
        cand = (grow[:, None] + steps).ravel()  # the order the search meets them
        keep = ~seen[cand]
        cand = cand[keep]
        if not cand.size:
            break
        pos = count[:cand.size]
        slot[cand[::-1]] = pos[::-1]  # the first of equal indices written last: it stays
        first = slot[cand] == pos
        front = cand[first]
        own[front] = own[grow].repeat(4)[keep][first]
        seen[front] = True
        reached.append(front)
        sizes.append(front.size)
    idx = np.concatenate(reached)
    dist = np.repeat(np.arange(len(sizes), dtype=np.int64), sizes)
    return own[idx], dist, labels, (idx // pc - 1) * cols + idx % pc - 1
