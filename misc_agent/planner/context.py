"""One tick's view of the world for one robot (``_Ctx``): the replica grid with this tick's own writes,
the other robots' cells, and what is open, held or blocked.  Its searches are in ``search.py``."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from misc_agent.planner.others import Others
from misc_agent.planner.search import WorkSearch
from misc_mapstore.protocol.cells import STEPS, Cell, robot_order
from misc_mapstore.protocol.lattice import COVERED, PLANNED, CellWrite, Grid
from misc_mapstore.protocol.messages import Announce


class _Ctx(WorkSearch):
    """One tick's view: the replica grid plus this tick's own writes, and the other robots.

    The other robots come from the tick's shared ``_Index``; the sets a search needs
    (``robot_cells``, ``maybe_cells``, ``claims``, ``active_pos``, ``goals``, ``starts``) are built
    from it on first use, and the hot path asks ``is_robot`` / ``is_maybe`` / ``held`` instead."""

    __slots__ = ("p", "grid", "data", "cols", "rows", "pending", "writes", "walls", "fixed_walls", "_xrobot", "_xmaybe",
                 "permanent", "others", "unsure", "_work", "_ix", "_me", "_heading", "_rc", "_mc", "_claims",
                 "_active", "_goals", "_starts", "_goal_of", "_merged", "_owner", "_not_mine", "_bound",
                 "_bfs_depth", "raised", "_split")

    def __init__(self, p, grid: Grid, others: Mapping[str, Announce], failed) -> None:
        self.p = p
        self.grid = grid
        self.data = grid.data
        self.cols = grid.cols
        self.rows = grid.rows
        self.pending: dict[int, int] = {}
        self.raised = False  # a pending write above PLANNED (but the robot's own cell COVERED) was made
        self.writes: list[CellWrite] = []
        self.walls: set[Cell] = set()
        # of ``walls``, the ones felt or bumped into as fixed geometry: the move there is blocked
        # (``blocked_edges``), the cell may still be reached from another side (a thin wall on the border,
        # geometry between the two cells), so searches keep it
        self.fixed_walls: set[Cell] = set()
        self._xrobot: set[Cell] = set()  # failed robots' bodies (and cells they may be in), robots felt
        self._xmaybe: set[Cell] = set()
        self.permanent: set[Cell] = set()  # failed or ended robots' bodies
        view = others if type(others) is Others and others.failed is failed else Others.of(others, failed)
        self.others = view
        self.unsure: dict[Cell, str] = {}  # cells a failed robot may be in (not yet known which)
        self._work: bool | None = None
        self._merged: bytes | bytearray | None = None
        ix = self._ix = view._index or view.index()
        me = self._me = p.robot
        self._heading = p.heading
        self._rc = self._mc = self._claims = self._active = self._goals = self._starts = self._goal_of = None
        self._owner = self._not_mine = None
        self._bound: tuple[bool, float] | None = None  # (yield_work, own_work_bound)
        self._split = None  # (what it read, ``TeamRules._share_split``'s answer): the last split of this tick
        self._bfs_depth = 0  # the depth a breadth-first search reached when its budget ran out
        for rid, a in ix.failed_items:
            if rid == me:
                continue
            c = a.cell
            # a failed robot's body: where it last said it was, or where it was driving to;
            # the planner learns which (by bumping into it, or by passing the other cell)
            body = p.bodies.get(rid)
            if body is None:
                t = a.target
                if a.moving and t is not None and t != c:
                    if p.cell == c or p.cell == t:
                        body = t if p.cell == c else c
                    else:
                        # not held: driving into it tells (a bump there is the body, not a wall)
                        self._xmaybe.add(c)
                        self._xmaybe.add(t)
                        self.unsure[c] = rid
                        self.unsure[t] = rid
                        continue
                else:
                    body = c
                p.bodies[rid] = body
            self.permanent.add(body)
            self._xrobot.add(body)

    # -- the other robots ------------------------------------------------------------------------

    def is_robot(self, n: Cell) -> bool:
        """Is another robot (best estimate) in ``n`` now, or entering it?"""
        rc = self._rc
        if rc is not None:
            return n in rc
        if n in self._xrobot:
            return True
        lst = self._ix.occ.get(n)
        if lst is None:
            return False
        me, h = self._me, self._heading
        for rid, hh in lst:  # noqa: SIM110 - a loop: no generator on the hot path
            if rid != me and hh != h:
                return True
        return False

    def is_maybe(self, n: Cell) -> bool:
        """May another robot still be in ``n`` (a move that could bump)?"""
        mc = self._mc
        if mc is not None:
            return n in mc
        if n in self._xmaybe:
            return True
        lst = self._ix.maybe.get(n)
        if lst is None:
            return False
        me = self._me
        return any(rid != me for rid in lst)

    def add_robot_cell(self, n: Cell) -> None:
        self._xrobot.add(n)
        if self._rc is not None:
            self._rc.add(n)

    @property
    def robot_cells(self) -> set[Cell]:
        """Where other robots are (best estimate) now, or are entering."""
        rc = self._rc
        if rc is None:
            me, h = self._me, self._heading
            # {n for n in occ if some entry (rid, hh) has rid != me and hh != h}: every cell of occ but
            # those whose entries are all ours or all of our heading (only cells with such an entry)
            occ = self._ix.occ
            cells, by_robot, by_heading = self._ix.occ_sets()
            rc = set(cells)
            for n in (*by_robot.get(me, ()), *by_heading[h]):
                for rid, hh in occ[n]:
                    if rid != me and hh != h:
                        break
                else:
                    rc.discard(n)
            rc |= self._xrobot
            self._rc = rc
        return rc

    @property
    def maybe_cells(self) -> set[Cell]:
        """Where other robots may still be (a move that could bump)."""
        mc = self._mc
        if mc is None:
            me = self._me
            mc = {n for n, lst in self._ix.maybe.items() if any(rid != me for rid in lst)}
            mc |= self._xmaybe
            self._mc = mc
        return mc

    @property
    def claims(self) -> dict[Cell, str]:
        """Cells other (waiting) robots intend to enter next."""
        cl = self._claims
        if cl is None:
            me = self._me
            cl = {}
            for n, lst in self._ix.claims.items():
                for rid in reversed(lst):
                    if rid != me:
                        cl[n] = rid
                        break
            self._claims = cl
        return cl

    @property
    def active_pos(self) -> dict[str, Cell]:
        """Robots at work (not waiting), where they are."""
        ac = self._active
        if ac is None:
            me = self._me
            ac = self._active = {rid: c for rid, c in self._ix.active.items() if rid != me}
        return ac

    @property
    def goals(self) -> list[Cell]:
        """Where other robots' trips end: work they have taken."""
        g = self._goals
        if g is None:
            me = self._me
            g = self._goals = [c for rid, c in self._ix.goals if rid != me]
        return g

    @property
    def goal_of(self) -> dict[str, Cell]:
        """The same goals, by robot."""
        g = self._goal_of
        if g is None:
            me = self._me
            g = self._goal_of = {rid: c for rid, c in self._ix.goals if rid != me}
        return g

    @property
    def starts(self) -> set[Cell]:
        """The other robots' start cells."""
        st = self._starts
        if st is None:
            me = self._me
            st = self._starts = {c for rid, c in self._ix.starts if rid != me}
        return st

    def active_by_order(self) -> list[tuple[str, Cell]]:
        """``active_pos`` as (robot, cell) in robot order."""
        me = self._me
        return [kv for kv in self._ix.active_by_order() if kv[0] != me]

    def goals_by_order(self) -> list[tuple[str, Cell]]:
        """``goal_of`` as (robot, cell) in robot order."""
        me = self._me
        return [kv for kv in self._ix.goals_by_order() if kv[0] != me]

    def nearest_rival(self, near) -> tuple[np.ndarray, np.ndarray, int]:
        """The rivals (``rivals``: robots at work and, with ``yield_goals``, their goals) nearest to
        some cells: (Manhattan distance, the robot-order rank of the lowest-id rival at that
        distance, this robot's rank).  ``near(points)`` gives (distance, first index) of the nearest
        of ``points`` for those cells (``WorkCells.nearest`` or ``gridindex.nearest``); at least one
        robot is at work."""
        act = self.active_by_order()
        gl = self.goals_by_order() if self.p.yield_goals else []
        ids = sorted({rid for rid, _ in act} | {rid for rid, _ in gl} | {self._me}, key=robot_order)
        rank = {rid: k for k, rid in enumerate(ids)}
        d, w = near(tuple(pos for _, pos in act))
        best = np.array([rank[rid] for rid, _ in act], dtype=np.int64)[w]
        if gl:
            dg, wg = near(tuple(pos for _, pos in gl))
            bg = np.array([rank[rid] for rid, _ in gl], dtype=np.int64)[wg]
            best = np.where(d < dg, best, np.where(dg < d, bg, np.minimum(best, bg)))
            d = np.minimum(d, dg)
        return d, best, rank[self._me]

    def in_bounds(self, n: Cell) -> bool:
        return 0 <= n[0] < self.rows and 0 <= n[1] < self.cols

    def rivals(self) -> list[tuple[str, Cell]]:
        """Where the robots at work are, and (``yield_goals``) where those on a trip will be: work
        nearer to a robot's goal than to us is work it reaches first (a race otherwise)."""
        out = list(self.active_pos.items())
        if self.p.yield_goals:
            out += list(self.goal_of.items())
        return out

    def val(self, n: Cell) -> int:
        i = n[0] * self.cols + n[1]
        v = self.data[i]
        pending = self.pending
        if pending:
            pv = pending.get(i)
            if pv is not None and pv > v:
                return pv
        return v

    def write(self, n: Cell, state: int) -> None:
        r, c = n
        i = r * self.cols + c
        v = self.data[i]
        pv = self.pending.get(i)
        if pv is not None and pv > v:
            v = pv
        if v < state:
            self.pending[i] = state
            self.writes.append((r, c, state))
            self._merged = None
            if state > PLANNED:
                self.raised = True

    def is_open(self, n: Cell) -> bool:
        """Uncovered, not known blocked, not a failed body."""
        r, c = n
        if not (0 <= r < self.rows and 0 <= c < self.cols):
            return False
        if (self.walls and n in self.walls) or (self.permanent and n in self.permanent):
            return False
        i = r * self.cols + c
        if self.data[i] > PLANNED:
            return False  # this tick's writes only raise a cell
        pending = self.pending
        if pending:
            pv = pending.get(i)
            if pv is not None and pv > PLANNED:
                return False
        return True

    def may_hold(self, n: Cell) -> bool:
        """False when ``held(n)`` is surely False: no robot, body or claim is indexed at ``n`` (a quick
        test before the full one; ``robot_cells`` only ever holds cells of ``_ix.occ`` and ``_xrobot``)."""
        return n in self._ix.occ or n in self._ix.claims or n in self._xrobot

    def held(self, n: Cell) -> bool:
        """Another robot is (or is about to be) in ``n``, or claims it with priority over us."""
        if self.is_robot(n):
            return True
        if n not in self._ix.claims:
            return False
        c = self.claims.get(n)
        return c is not None and robot_order(c) < robot_order(self.p.robot)

    def holder(self, n: Cell) -> str | None:
        for rid, a in self.others.items():
            if rid == self.p.robot or a is None:
                continue
            if tuple(a.cell) == n or (a.target is not None and tuple(a.target) == n):
                return rid
        return None

    def can_enter(self, n: Cell) -> bool:
        """Known free (COVERED or PLANNED), no wall felt, no failed body."""
        if not self.in_bounds(n) or n in self.walls or n in self.permanent:
            return False
        v = self.val(n)
        return v in (COVERED, PLANNED)

    def open_neighbours(self, n: Cell) -> list[Cell]:
        out = []
        for dr, dc in STEPS:
            m = (n[0] + dr, n[1] + dc)
            if self.is_open(m) and self.val(m) == PLANNED:
                out.append(m)
        return out

    def felt_robots(self) -> set[Cell]:
        """The cells felt or bumped into this tick that the searches leave out: robots.  A wall felt or
        bumped into blocks the move there, not the cell (the searches read that from the edges): a cell
        beyond a thin wall stays reachable from its other sides."""
        return self.walls - self.fixed_walls if self.fixed_walls else self.walls

    def _blocked(self, avoid_robots: bool, avoided: bool = True) -> set[int]:
        """Flat cells the searches leave out: failed bodies, robots felt this tick, with ``avoid_robots``
        every robot's cell, and with ``avoided`` the cells this robot avoids for a while (``p.avoid``)."""
        cols = self.cols
        cells = self.permanent | self.felt_robots()
        if avoid_robots:
            cells = cells | self.robot_cells
        if avoided and self.p.avoid:
            t = self.p.tick
            for n, until in list(self.p.avoid.items()):
                if until < t:
                    del self.p.avoid[n]
                elif n != self.p.cell:
                    cells = cells | {n}
        return {c[0] * cols + c[1] for c in cells}

    def merged(self) -> bytes | bytearray:
        """The grid's states with this tick's writes merged in (flat, ``_state(i) == merged()[i]``),
        for the searches: one copy per tick rather than a lookup per cell visited."""
        m = self._merged
        if m is None:
            pending = self.pending
            if pending:
                m = bytearray(self.data)
                for i, v in pending.items():
                    if v > m[i]:
                        m[i] = v
            else:
                m = self.data
            self._merged = m
        return m

    def _state(self, i: int) -> int:
        v = self.data[i]
        pv = self.pending.get(i)
        return pv if pv is not None and pv > v else v


def _open_beside(ctx: _Ctx, n: Cell, but: Cell) -> bool:
    """Is a neighbour of ``n`` other than ``but`` ``ctx.is_open``?  (``ctx.is_open`` of each, written out,
    stopping at the first open one.)"""
    rows, cols, data = ctx.rows, ctx.cols, ctx.data
    walls, permanent, pending = ctx.walls, ctx.permanent, ctx.pending
    r0, c0 = n
    for dr, dc in STEPS:
        r, c = r0 + dr, c0 + dc
        if not (0 <= r < rows and 0 <= c < cols):
            continue
        m = (r, c)
        if m == but or (walls and m in walls) or (permanent and m in permanent):
            continue
        i = r * cols + c
        if data[i] > PLANNED:
            continue
        if pending:
            pv = pending.get(i)
            if pv is not None and pv > PLANNED:
                continue
        return True
    return False
