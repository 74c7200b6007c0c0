"""Dead ends and the team rules (``Planner``'s ``TeamRules`` part): with no candidate round it, where a
robot goes next, the trip priced against the work in sight (``trip_factor``) and against the work
ahead of the robots at work (``trip_eta``), and the share of work an idle robot takes (``share_work``)."""

from __future__ import annotations

from collections import deque

import numpy as np

import misc_agent.planner.switches as switches
from misc_agent.gridindex import flat_isin, nearest, work_cells
from misc_agent.planner.context import _Ctx
from misc_agent.planner.memo import Reads, read_cells
from misc_agent.planner.neighbourhood import _DONE, _FALLBACK, _STOPPED, _TO_GATE, _TO_PLANNED, _WAITING
from misc_mapstore.protocol.cells import Cell, robot_order
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN
from misc_mapstore.protocol.messages import Action

# ``free_work``: the most cells its searches (the nearest work cell, a cell's unexplored pocket) look at
FREE_SEARCH_LIMIT = 4000
# ``free_work``: a cell is taken when the way from a robot at work, a goal or other work is longer than this
# times the robot's own (from another waiting robot: longer at all), as ``trip_eta`` does not race one nearly as near
FREE_MARGIN = 1.25


def _nearest_work_cell(st, s: int, block: set[int], edges: dict[int, set[int]], is_work: bytearray,
                       rows: int, cols: int, limit: int) -> tuple[int, dict[int, int], list[int]]:
    """``_free_work``'s search for the nearest work cell: breadth-first from flat index ``s`` over the
    cells ``st`` (flat states) does not know blocked, not into ``block`` nor across a wall of
    ``edges``; UNKNOWN cells are reached, not walked through; it stops at the first cell with
    ``is_work`` reached, or once ``limit`` cells are reached.  (that cell, -1: none; the search's
    ``prev`` links; the cells it took from its queue, in order: every cell it read is one of them or
    a neighbour of one, ``_FreeMemo``).  The four neighbours (north, east, south, west) written out."""
    south, last = rows * cols - cols, cols - 1
    prev = {s: -1}
    q = [s]  # (a list read from ``head``: the cells taken are ``q[:head]``)
    push = q.append
    head = 0
    while head < len(q) and len(prev) < limit:
        i = q[head]
        head += 1
        c = i % cols
        ei = edges.get(i) if edges else None
        if i >= cols:
            j = i - cols
            if j not in prev and j not in block and (ei is None or j not in ei) and st[j] != OBSTACLE:
                prev[j] = i
                if is_work[j]:
                    return j, prev, q[:head]
                if st[j] != UNKNOWN:
                    push(j)
        if c != last:
            j = i + 1
            if j not in prev and j not in block and (ei is None or j not in ei) and st[j] != OBSTACLE:
                prev[j] = i
                if is_work[j]:
                    return j, prev, q[:head]
                if st[j] != UNKNOWN:
                    push(j)
        if i < south:
            j = i + cols
            if j not in prev and j not in block and (ei is None or j not in ei) and st[j] != OBSTACLE:
                prev[j] = i
                if is_work[j]:
                    return j, prev, q[:head]
                if st[j] != UNKNOWN:
                    push(j)
        if c:
            j = i - 1
            if j not in prev and j not in block and (ei is None or j not in ei) and st[j] != OBSTACLE:
                prev[j] = i
                if is_work[j]:
                    return j, prev, q[:head]
                if st[j] != UNKNOWN:
                    push(j)
    return -1, prev, q[:head]


def _piece(st, is_work: bytearray, target: int, rows: int, cols: int, limit: int,
           stop: set[int]) -> set[int] | None:
    """``_free_work``'s piece of ``target``: the cells joined to it by a 4-connected run of UNKNOWN and
    PLANNED cells (``st``, flat states) or work cells (``is_work``), depth-first (a stack; neighbours
    north, east, south, west), given up once ``limit`` cells are in it.  None as soon as a cell of
    ``stop`` is in it: the piece, whatever more it would take, then has that cell (``_free_work``
    leaves a piece with a robot at work beside it or a goal in it; the same answer, from fewer cells)."""
    if target in stop:
        return None
    south, last = rows * cols - cols, cols - 1
    seen = {target}
    add = seen.add
    todo = [target]
    pop, push = todo.pop, todo.append
    while todo and len(seen) < limit:
        i = pop()
        c = i % cols
        if i >= cols:
            j = i - cols
            if j not in seen and (st[j] <= PLANNED or is_work[j]):
                if j in stop:
                    return None
                add(j)
                push(j)
        if c != last:
            j = i + 1
            if j not in seen and (st[j] <= PLANNED or is_work[j]):
                if j in stop:
                    return None
                add(j)
                push(j)
        if i < south:
            j = i + cols
            if j not in seen and (st[j] <= PLANNED or is_work[j]):
                if j in stop:
                    return None
                add(j)
                push(j)
        if c:
            j = i - 1
            if j not in seen and (st[j] <= PLANNED or is_work[j]):
                if j in stop:
                    return None
                add(j)
                push(j)
    return seen


class _FreeMemo:
    """The last ``_nearest_work_cell`` search of a robot and what it read (``memo.Reads``): a waiting
    robot looks again every few ticks from the same cell, mostly over the same covered cells.  The
    search reads, for the cells it took from its queue and their neighbours, their states, whether
    they are work and whether they are blocked, and the walls felt from them (``key``: the start and
    ``blocked_edges``, which only ever grows); where those are all as they were, it gives the same
    answer."""

    __slots__ = ("key", "reads", "target", "path")

    def __init__(self, key, popped: list[int], rows: int, cols: int, st, is_work: bytearray,
                 block: set[int], target: int, path: list[Cell] | None) -> None:
        self.key = key
        self.reads = Reads(read_cells(popped, rows, cols), (st, is_work), (block,))
        self.target = target
        self.path = tuple(path) if path is not None else None

    def holds(self, st, is_work: bytearray, block: set[int]) -> bool:
        """Does the search read the same now (its ``key`` already compared)?"""
        return self.reads.holds((st, is_work), (block,))


class TeamRules:
    """Dead ends and the team rules of ``Planner`` (its state is ``Planner``'s)."""

    def _dead_end(self, ctx: _Ctx, events: list[str]) -> tuple[Action, Cell | None, bool]:
        if self.phase == _WAITING and self.tick < self._idle_until:
            return Action.WAIT, None, False
        rejoin = False
        nearest = None
        while self.gate_stack:
            gate = self.gate_stack[-1]
            goals = set(ctx.open_neighbours(gate))
            if ctx.is_open(gate):
                goals.add(gate)
            if goals:
                path = ctx.path_to(goals, avoid_robots=self.waited > 0)
                if path and self.policy == "rejoin" and self.gate_shortcut:
                    # other work much nearer than the GATE: do it first, the GATE stays on the stack
                    if nearest is None:
                        nearest = ctx.nearest_work(self.yield_work, avoid_robots=self.waited > 0) or ((), "")
                    if nearest[0] and len(nearest[0]) < len(path):
                        break
                self.gate_stack.pop()
                events.append(f"gate-closed {gate[0]},{gate[1]}")
                if path:
                    self._start_route(path, "gate")
                    self.phase = _TO_GATE
                    res = self._follow_route(ctx, events)
                    if res is not None:
                        return res
                continue
            self.gate_stack.pop()
            events.append(f"gate-closed {gate[0]},{gate[1]}")
            if ctx.active_pos:
                if self.policy == "paper":
                    # the paper: no planned cell at the GATE, another robot took that side: stop
                    # (only while another robot is at work: "at least one robot goes on")
                    self.phase = _STOPPED
                    return Action.STOP, None, False
                rejoin = True  # where the paper would stop; counted as fallback moves
        priced = self.trip_factor > 0 and ctx.active_pos
        if priced:
            # a trip that is long against the work left (planned and unknown cells, shared with the
            # robots at work) costs more moves than it saves time: leave that work to the robots
            # at work, and take it if they stop or fail
            left = ctx.work_left() if self.trip_price == "sight" else ctx.data.count(PLANNED) + ctx.data.count(UNKNOWN)
            limit = self.trip_factor * left
        if priced and ctx.own_work_bound(self.yield_work) * (len(ctx.active_pos) + 1) > limit:
            goal = None  # any way to work of its own is that long: no search (the same answer)
            if switches.CHECK:
                found = ctx.nearest_work(self.yield_work, avoid_robots=self.waited > 0)
                if found is not None and not len(found[0]) * (len(ctx.active_pos) + 1) > limit:
                    raise AssertionError(f"own_work_bound too high: a trip of {len(found[0])} was found")
        else:
            goal = ctx.nearest_work(self.yield_work, avoid_robots=self.waited > 0,
                                    refused=(len(ctx.active_pos) + 1, limit) if priced else None)
            if goal is not None and priced and len(goal[0]) * (len(ctx.active_pos) + 1) > limit:
                goal = None
        # (``_eta_most`` bounds by Manhattan distance, and a way round walls is longer: with
        # ``trip_eta_by="path"`` no bound, and it is not computed)
        if goal is None and priced and self.trip_eta > 0 and self.policy == "rejoin" and \
                ctx.own_work_bound(self.yield_work) < float("inf") and \
                (most := float("inf") if self.trip_eta_by == "path" else self._eta_most(ctx)) > 0:
            # priced out, but no robot at work would be there soon (it has other work ahead of it):
            # the trip shortens the run rather than racing that robot; take it
            found = ctx.nearest_work(self.yield_work, avoid_robots=self.waited > 0,
                                     refused=(self.trip_eta, most) if most < float("inf") else None)
            if found is not None:
                need = self.trip_eta * len(found[0])
                eta = self._eta(ctx, found[0][-1])
                if need >= eta and self.trip_eta_by == "path":
                    eta = self._eta_path(ctx, found[0][-1], need)
                if need < eta:
                    goal = found
        if goal is None and self.share_work and ctx.active_pos:
            goal = self._share(ctx)
        if goal is None and self.free_work and self.policy == "rejoin" and ctx.active_pos:
            goal = self._free_work(ctx)
        if self.suspects:
            # a suspect nearer than the work (or no work of its own): try it on the way
            verify = self._verify_route(ctx)
            if verify is not None and (goal is None or len(verify[0]) < len(goal[0])):
                goal = verify
        if goal is None and self.deferred and not ctx.any_work_left():
            # before it ends: the suspects put aside (out of reach then, or another robot on the side)
            self.suspects.extend(s for s in self.deferred if s not in self.suspects)
            self.deferred = []
            goal = self._verify_route(ctx)
        if goal is None:
            if ctx.any_work_left():
                # work remains, but nearer to others (or behind them): wait, looking again now and
                # then (less often the longer it waits), and take it if it falls to this robot
                if self.phase != _WAITING:
                    self._idle_backoff = 1
                self.phase = _WAITING
                self._idle_until = self.tick + self._idle_backoff
                self._idle_backoff = min(8, self._idle_backoff * 2)
                return Action.WAIT, None, False
            self.phase = _DONE
            return Action.STOP, None, False
        path, kind = goal
        if not path:
            return Action.WAIT, None, False
        self._start_route(path, "rejoin" if rejoin and kind == "planned" else kind)
        self.phase = _FALLBACK if kind in ("frontier", "verify") else _TO_PLANNED
        res = self._follow_route(ctx, events)
        return res or (Action.WAIT, None, False)

    def _share(self, ctx: _Ctx) -> tuple[list[Cell], str] | None:
        """No work of its own: take the far end of the largest share of work another robot has.

        The work cells (PLANNED, and frontiers) are split among the robots at work and this one by
        Manhattan distance (ties to the lower id); the robot at work with the most cells keeps the
        near part and this robot takes the cell of that share where it is least far behind, when
        its trip there is shorter than half the share (the two then finish that share sooner than
        one alone) and no other waiting robot is nearer to that cell.  Pure and deterministic:
        the same map and announcements give the same choice."""
        if self.yield_by == "manhattan":
            rivals = ctx.active_by_order()
            split = self._share_split(ctx, rivals)
            if split is None:
                return None
            idx, best_d, owner, dme = split
        else:
            view = self._work_view(ctx)
            if view is None:
                return None
            idx, rr, cc = view
            r0, c0 = self.cell
            dme = np.abs(rr - r0) + np.abs(cc - c0)
            rivals = sorted(ctx.active_pos.items(), key=lambda kv: robot_order(kv[0]))
            mine = robot_order(self.robot)
            # (yield_by "path") the nearest robot owns a cell, ties to the lower id: participants in id order
            people = sorted([(mine, -1, self.cell)] + [(robot_order(rid), n, pos) for n, (rid, pos) in enumerate(rivals)])
            best_d = np.full(idx.size, 1 << 30)
            owner = np.full(idx.size, -1)
            # the same split by shortest paths (ctx.path_split), and our own way to each cell
            own, dist, labels = ctx.path_split()
            index = {o: n for o, n, _ in people}
            to_n = np.array([index.get(lab, -1) for lab in labels] + [-1], dtype=np.int64)
            o = own[idx]
            owner = to_n[o]  # (own -1: the last entry, -1)
            best_d = np.where(o >= 0, dist[idx], best_d)
            mine_d = ctx.path_from_me()[idx]
            dme = np.where(mine_d >= 0, mine_d, 1 << 30)
        mine = robot_order(self.robot)
        counts = np.bincount(owner[owner >= 0], minlength=len(rivals))
        if counts.size == 0 or counts.max() == 0:
            return None
        big = int(np.argmax(counts))  # the lowest index (id) among equals
        share = int(counts[big])
        sel = owner == big
        cand, dr, dm = idx[sel], best_d[sel], dme[sel]
        # least far behind the robot at work, then nearest to us, then the lowest index
        order = np.lexsort((cand, dm, dm - dr))
        waiting = [a.cell for rid, a in ctx.others.items()
                   if rid != self.robot and a is not None and a.phase == _WAITING and rid not in ctx.p._failed_at]
        waiting_ids = [rid for rid, a in ctx.others.items()
                       if rid != self.robot and a is not None and a.phase == _WAITING and rid not in ctx.p._failed_at]
        for o in order[:3]:
            target = int(cand[o])
            d = int(dm[o])
            if 2 * d >= share:
                return None
            t = divmod(target, self.cols)
            if any(abs(w[0] - t[0]) + abs(w[1] - t[1]) < d or
                   (abs(w[0] - t[0]) + abs(w[1] - t[1]) == d and robot_order(wid) < mine)
                   for w, wid in zip(waiting, waiting_ids, strict=True)):
                continue
            unknown = ctx._state(target) == UNKNOWN
            path = ctx._astar(target, {target}, self.waited > 0, unknown)
            if path and 2 * len(path) < share:
                return path, "frontier" if unknown else "planned"
        return None

    def _free_work(self, ctx: _Ctx) -> tuple[list[Cell], str] | None:
        """No work of its own, no share: take the work cell nearest to this robot by path when the
        way there is shorter than the way to that cell from anything else that could cover it
        (``free_work``).  The cell's piece (the work cells joined to it through UNKNOWN and PLANNED
        cells: the pocket it opens) is left out, and left to a robot at work beside that pocket or
        a trip into it (it covers its way there).  The gap is the shortest way over COVERED cells
        (the walks that repeat) from the cell to another work cell, a robot at work or a goal another
        robot is travelling to (taken when longer than ``FREE_MARGIN`` x this robot's way: one
        nearly as near is not raced), or to another waiting robot (announced WAITING; taken when
        longer at all).  The team walks at least the gap to cover that piece some other way; this
        robot walks less.  By paths, not Manhattan distance: in a maze the two are far apart.  From
        the grid, the announcements and the walls this robot felt."""
        rivals = ctx.active_by_order()
        split = self._share_split(ctx, rivals)
        if split is None:
            return None
        cols, rows = self.cols, self.rows
        south, last = rows * cols - cols, cols - 1
        st = ctx.merged()
        edges = self.edges_from()
        # the nearest work cell by path (breadth-first, bounded; the same search as the last one when
        # nothing it looked at changed, ``_FreeMemo``)
        block = ctx._blocked(self.waited > 0)
        s = self.cell[0] * cols + self.cell[1]
        is_work = bytearray(rows * cols)  # 1: a work cell of this robot's view
        np.frombuffer(is_work, dtype=np.uint8)[split[0]] = 1
        memo = self._free_memo
        key = (s, id(self.blocked_edges), len(self.blocked_edges), FREE_SEARCH_LIMIT)
        if switches.MEMO and memo is not None and memo.key == key and memo.holds(st, is_work, block):
            target, path = memo.target, memo.path
        else:
            target, prev, popped = _nearest_work_cell(st, s, block, edges, is_work, rows, cols,
                                                      FREE_SEARCH_LIMIT)
            path = ctx._unwind(prev, target) if target >= 0 else None
            self._free_memo = _FreeMemo(key, popped, rows, cols, st, is_work, block, target, path)
        if target < 0:
            return None
        path = list(path)
        d = len(path)
        # the target's piece: the work cells joined to it by a 4-connected run of UNKNOWN and PLANNED
        # cells (a pocket not yet explored, with every way into it), bounded.  A robot at work beside the
        # pocket, or a trip into it, covers its way there: left to it (the piece search stops at the
        # first such cell)
        stop = {r * cols + c for r, c in ctx.goals}
        for r, c in [pos for _, pos in rivals]:
            i = r * cols + c
            stop.update((i, i - cols, i + 1, i + cols, i - 1))
        seen = _piece(st, is_work, target, rows, cols, FREE_SEARCH_LIMIT, stop)
        if seen is None:
            return None
        # the sources: the work cells outside the piece, the robots at work and the goals
        points = [pos for _, pos in rivals] + list(ctx.goals)
        at = {r * cols + c for r, c in points if 0 <= r < rows and 0 <= c < cols}
        n = rows * cols

        def source(j: int) -> bool:
            return (0 <= j < n and is_work[j] and j not in seen) or j in at

        waiting = {a.cell[0] * cols + a.cell[1] for rid, a in ctx.others.items()
                   if rid != self.robot and a is not None and a.phase == _WAITING and rid not in self._failed_at}
        waiting = {w for w in waiting if not source(w)}
        reach = int(FREE_MARGIN * d)  # (a robot at work or a trip nearly as near: not raced)
        # the gap: breadth-first from the target over COVERED cells (the walks that repeat) to the nearest
        # source, given up past FREE_MARGIN x d (it is longer)
        dist = {target: 0}
        q = deque([target])
        while q:
            i = q.popleft()
            g = dist[i] + 1
            if g > reach:
                break
            c = i % cols
            ei = edges.get(i) if edges else None
            for j, ok in ((i - cols, i >= cols), (i + 1, c != last), (i + cols, i < south), (i - 1, c != 0)):
                if not ok or j in dist or (ei is not None and j in ei):
                    continue
                if source(j) or (g <= d and j in waiting):
                    return None  # another way there is no longer than this robot's (or not much longer)
                if st[j] != COVERED:
                    continue
                dist[j] = g
                q.append(j)
        return path, "frontier" if st[target] == UNKNOWN else "planned"

    def _eta(self, ctx: _Ctx, target: Cell) -> float:
        """When the first robot at work would reach ``target``: the least, over the robots at work, of
        its Manhattan distance there plus its backlog, the work cells it owns (the split of ``_share``,
        Manhattan) nearer to it than ``target``: it covers those first (``trip_eta``)."""
        rivals = ctx.active_by_order()
        split = self._share_split(ctx, rivals)
        if split is None:
            return float("inf")
        _, best_d, owner, _ = split
        best = float("inf")
        for n, (_, (r, c)) in enumerate(rivals):
            d = abs(r - target[0]) + abs(c - target[1])
            best = min(best, d + int(np.count_nonzero((owner == n) & (best_d < d))))
        return best

    def _eta_path(self, ctx: _Ctx, target: Cell, need: float) -> float:
        """``_eta`` with the robots at work's ways round the walls known (``trip_eta_by="path"``): for each,
        the longer of its shortest way to ``target`` over every cell not known blocked (OBSTACLE or a
        wall this robot felt; UNKNOWN cells pass, so the way is never longer than its real one, and
        never shorter than its Manhattan distance) and ``_eta``'s Manhattan distance plus backlog (the
        backlog's cells may lie on that way: not added twice); the least over them.  Searched
        breadth-first from ``target`` up to ``need``: a robot further away is later than ``need``
        (``inf`` when none is nearer)."""
        rivals = ctx.active_by_order()
        split = self._share_split(ctx, rivals)
        if split is None:
            return float("inf")
        _, best_d, owner, _ = split
        cols, rows = self.cols, self.rows
        south, last = rows * cols - cols, cols - 1
        where: dict[int, list[int]] = {}
        for n, (_, (r, c)) in enumerate(rivals):
            where.setdefault(r * cols + c, []).append(n)
        st = ctx.merged()
        edges = self.edges_from()
        t = target[0] * cols + target[1]
        dist = {t: 0}
        q = deque([t])
        best = float("inf")
        while q:
            i = q.popleft()
            d = dist[i]
            if d >= best or d > need:
                break  # (every robot not reached yet is at least this far)
            for n in where.get(i, ()):
                r, c = rivals[n][1]
                m = abs(r - target[0]) + abs(c - target[1])
                best = min(best, max(d, m + int(np.count_nonzero((owner == n) & (best_d < m)))))
            c = i % cols
            ei = edges.get(i) if edges else None
            for j, ok in ((i - cols, i >= cols), (i + 1, c != last), (i + cols, i < south), (i - 1, c != 0)):
                if not ok or j in dist or (ei is not None and j in ei) or st[j] == OBSTACLE:
                    continue
                dist[j] = d + 1
                q.append(j)
        return best

    def _eta_most(self, ctx: _Ctx) -> float:
        """The most ``_eta`` of a work cell of this robot's own in ``_share``'s split can be, where
        ``trip_eta`` x its Manhattan distance (no way there is shorter) is below it; 0: no trip can pay
        this tick, no search is made.  A way of n cells with ``trip_eta`` x n above it cannot pay
        either, so the search may refuse it (on a large map with many waiting robots the searches
        would dominate); the answer is the one a full search would give.  ``inf``: not known."""
        if ctx.own_work_bound(self.yield_work) <= 1 or not self.yield_work or self.yield_slack != 1 or \
                self.yield_by != "manhattan":
            return float("inf")  # (a neighbour: cheap, and not always among the split's cells; other yield rules)
        rivals = ctx.active_by_order()
        split = self._share_split(ctx, rivals)
        if split is None:
            return float("inf")
        idx, best_d, owner, dme = split
        mine = owner < 0
        if not mine.any():
            return 0.0
        rr, cc = np.divmod(idx[mine], self.cols)
        need = self.trip_eta * dme[mine]
        eta = np.full(rr.size, np.inf)
        for n, (_, (r, c)) in enumerate(rivals):
            d = np.abs(rr - r) + np.abs(cc - c)
            ahead = np.sort(best_d[owner == n])
            eta = np.minimum(eta, d + np.searchsorted(ahead, d, side="left"))
        pays = need < eta
        return float(eta[pays].max()) if pays.any() else 0.0

    def _work_view(self, ctx: _Ctx):
        """This robot's view of the work cells (PLANNED and frontiers), from whole-grid masks: its
        PLANNED writes in, its other writes, the robots, bodies and walls felt out, and the cells within
        ``reserve_radius`` of another robot's goal out; (flat indices, rows, cols), or None when none is
        left.  ``_share`` with ``yield_by="path"`` splits these; ``_share_split`` gets the same cells
        from ``gridindex`` (and the tests check it against this)."""
        work = (ctx.grid.array == PLANNED) | ctx._frontier_mask()
        flat = work.reshape(-1)
        for i, v in ctx.pending.items():
            flat[i] = v == PLANNED
        for c in ctx.robot_cells | ctx.permanent | ctx.walls:
            if ctx.in_bounds(c):
                work[c] = False
        idx = np.flatnonzero(flat)
        if idx.size == 0:
            return None
        rr, cc = np.divmod(idx, self.cols)
        if self.reserve_radius > 0 and ctx.goals:
            keep = np.ones(idx.size, dtype=bool)
            for gr, gc in ctx.goals:  # work another robot is travelling to
                keep &= (np.abs(rr - gr) + np.abs(cc - gc)) > self.reserve_radius
            idx, rr, cc = idx[keep], rr[keep], cc[keep]
            if idx.size == 0:
                return None
        return idx, rr, cc

    def _share_split(self, ctx: _Ctx, rivals: list[tuple[str, Cell]]):
        """``_share``'s split of the work cells by Manhattan distance, from the shared work cells and
        nearest robots of ``gridindex`` (the same cells and owners as the loop over the robots):
        (work cells, distance to the owner, owner (-1: this robot, else the index in ``rivals``),
        distance to this robot), or None when no work is left to share."""
        if not rivals:
            return None  # no share of another robot's
        w = work_cells(ctx.grid)
        # ``_share`` and ``_free_work`` (and ``_eta``) ask for it in one tick: made once while nothing it
        # reads changed (the grid's work cells, the rivals, the cell, this tick's writes, the robots,
        # bodies and walls felt (sets that only grow), the goals)
        key = (w, tuple(rivals), self.cell, tuple(ctx.pending.items()), len(ctx.robot_cells), len(ctx.permanent),
               len(ctx.walls), tuple(ctx.goals_by_order()) if self.reserve_radius > 0 else ())
        memo = ctx._split
        if memo is not None and memo[0] == key:
            return memo[1]
        got = ctx._split = (key, self._share_split_of(ctx, rivals, w))
        return got[1]

    def _share_split_of(self, ctx: _Ctx, rivals: list[tuple[str, Cell]], w):
        """``_share_split`` made afresh (``w``: the grid's ``gridindex.WorkCells``)."""
        cols = self.cols
        # this robot's view of the work cells: its PLANNED writes in, its other writes, the robots,
        # bodies and walls felt out
        drop = {i for i, v in ctx.pending.items() if v != PLANNED}
        rows = self.rows
        drop.update([r * cols + c for r, c in ctx.robot_cells | ctx.permanent | ctx.walls
                     if 0 <= r < rows and 0 <= c < cols])
        add = np.array([i for i, v in ctx.pending.items() if v == PLANNED and i not in drop], dtype=np.int64)
        n = rows * cols
        if add.size:
            add = add[~flat_isin(add, w.idx, n)]
        base = ~flat_isin(w.idx, np.fromiter(drop, dtype=np.int64, count=len(drop)), n) if drop else slice(None)
        act = tuple(pos for _, pos in rivals)
        rr, cc = w.rr[base], w.cc[base]
        dist, who = (a[base] for a in w.nearest(act))
        gd = None
        if self.reserve_radius > 0 and ctx.goals:
            goals = tuple(pos for _, pos in ctx.goals_by_order())
            gd = w.nearest(goals)[0][base]
        idx = w.idx[base]
        if add.size:
            ar, ac = np.divmod(add, cols)
            ad, aw = nearest(ar, ac, act)
            idx, rr, cc = np.concatenate((idx, add)), np.concatenate((rr, ar)), np.concatenate((cc, ac))
            dist, who = np.concatenate((dist, ad)), np.concatenate((who, aw))
            if gd is not None:
                gd = np.concatenate((gd, nearest(ar, ac, goals)[0]))
        if idx.size == 0:
            return None
        if gd is not None:  # work another robot is travelling to
            keep = gd > self.reserve_radius
            idx, rr, cc, dist, who = idx[keep], rr[keep], cc[keep], dist[keep], who[keep]
            if idx.size == 0:
                return None
        r0, c0 = self.cell
        dme = np.abs(rr - r0) + np.abs(cc - c0)
        mine = robot_order(self.robot)
        rank = sum(1 for rid, _ in rivals if robot_order(rid) < mine)  # robots before this one in order
        # the nearest robot owns a cell, ties to the lower id (this robot wins a tie with those after it)
        me_first = (dme < dist) | ((dme == dist) & (who >= rank))
        return idx, np.minimum(dme, dist), np.where(me_first, -1, who), dme
