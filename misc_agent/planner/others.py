"""The other robots of one tick: their announcements (``Others``) and the index of where each one is,
enters, claims and is going (``_Index``), built once per tick and shared by every planner of an engine."""

from __future__ import annotations

from collections.abc import Mapping

from misc_agent.planner.neighbourhood import _IDLE_PHASES
from misc_mapstore.protocol.cells import Cell, robot_order
from misc_mapstore.protocol.messages import Announce


class Others(dict):
    """The other robots' announcements of one tick (robot id -> ``Announce``), indexed once.

    A plain mapping works as ``others`` too; an engine that runs several planners on the same
    announcements passes one ``Others`` to all of them, so the index (who is, enters, claims,
    works where) is built once per tick rather than once per robot.  Treat it as read-only."""

    __slots__ = ("failed", "_index")

    def __init__(self, announces: Mapping[str, Announce] = (), failed=frozenset()) -> None:
        super().__init__(announces)
        self.failed = frozenset(failed)
        self._index = None

    @classmethod
    def of(cls, others: Mapping[str, Announce], failed) -> Others:
        if type(others) is cls and (others.failed is failed or others.failed == failed):
            return others
        return cls(others, failed)

    def index(self) -> _Index:
        ix = self._index
        if ix is None:
            ix = self._index = _Index(self)
        return ix


class _Index:
    """Where the robots that did not fail are, go and claim, by cell (insertion order = ``others`` order)."""

    __slots__ = ("occ", "maybe", "claims", "active", "goals", "starts", "failed_items", "_by_order",
                 "_goals_by_order", "_held_lines", "_occ_sets")

    def __init__(self, others: Others) -> None:
        failed = others.failed
        occ: dict[Cell, list[tuple[str, int]]] = {}  # cell -> (robot, h): held unless h is our heading
        maybe: dict[Cell, list[str]] = {}  # cells a moving robot may still be in
        claims: dict[Cell, list[str]] = {}  # cells waiting robots want next, in order
        active: dict[str, Cell] = {}  # robots at work and where
        goals: list[tuple[str, Cell]] = []
        starts: list[tuple[str, Cell]] = []
        failed_items: list[tuple[str, Announce]] = []
        for rid, a in others.items():
            if a is None:
                continue
            starts.append((rid, a.start))
            if rid in failed:
                failed_items.append((rid, a))
                continue
            c = a.cell
            t = a.target
            if a.moving and t is not None:
                occ.setdefault(t, []).append((rid, -1))
                maybe.setdefault(c, []).append(rid)
                # a robot moving ahead in our own direction leaves its cell free for us
                occ.setdefault(c, []).append((rid, a.heading))
                pos = t
            else:
                occ.setdefault(c, []).append((rid, -1))
                if t is not None:
                    claims.setdefault(t, []).append(rid)
                pos = c
            if a.phase not in _IDLE_PHASES:
                active[rid] = pos
                if a.goal is not None:
                    goals.append((rid, a.goal))
        self.occ = occ
        self.maybe = maybe
        self.claims = claims
        self.active = active
        self.goals = goals
        self.starts = starts
        self.failed_items = failed_items
        self._by_order: list[tuple[str, Cell]] | None = None
        self._goals_by_order: list[tuple[str, Cell]] | None = None
        self._held_lines: tuple[dict, dict] | None = None
        self._occ_sets: tuple | None = None

    def occ_sets(self) -> tuple[tuple[Cell, ...], dict[str, list[Cell]], tuple[list[Cell], ...]]:
        """``occ``'s cells, and by robot and by heading (0-3) the cells with an entry of that robot
        or heading (``_Ctx.robot_cells``: built once a tick rather than a pass over ``occ`` a robot)."""
        os_ = self._occ_sets
        if os_ is None:
            by_robot: dict[str, list[Cell]] = {}
            by_heading: tuple[list[Cell], ...] = ([], [], [], [])
            for n, lst in self.occ.items():
                for rid, hh in lst:
                    by_robot.setdefault(rid, []).append(n)
                    if hh >= 0:
                        by_heading[hh].append(n)
            os_ = self._occ_sets = (tuple(self.occ), by_robot, by_heading)
        return os_

    def held_lines(self) -> tuple[dict[int, list[int]], dict[int, list[int]]]:
        """The cells of ``occ`` and ``claims`` by row (row -> their columns) and by column (column ->
        their rows): ``Planner.fast_run``, a cell in neither is held by no one."""
        hl = self._held_lines
        if hl is None:
            by_row: dict[int, list[int]] = {}
            by_col: dict[int, list[int]] = {}
            for r, c in (*self.occ, *self.claims):
                by_row.setdefault(r, []).append(c)
                by_col.setdefault(c, []).append(r)
            hl = self._held_lines = (by_row, by_col)
        return hl

    def active_by_order(self) -> list[tuple[str, Cell]]:
        """``active`` as (robot, cell) in robot order."""
        bo = self._by_order
        if bo is None:
            bo = self._by_order = sorted(self.active.items(), key=lambda kv: robot_order(kv[0]))
        return bo

    def goals_by_order(self) -> list[tuple[str, Cell]]:
        """``goals`` in robot order."""
        go = self._goals_by_order
        if go is None:
            go = self._goals_by_order = sorted(self.goals, key=lambda kv: robot_order(kv[0]))
        return go


def _robot_at(occ: dict, n: Cell, me: str, h: int) -> bool:
    """``_Ctx.is_robot`` with no bodies: another robot is in ``n`` or entering it (``occ``: ``_Index.occ``;
    a robot that leaves ``n`` in our heading ``h`` leaves it free)."""
    lst = occ.get(n)
    if lst is None:
        return False
    for rid, hh in lst:  # noqa: SIM110 - a loop: no generator on the hot path
        if rid != me and hh != h:
            return True
    return False


def _maybe_at(maybe: dict, n: Cell, me: str) -> bool:
    """``_Ctx.is_maybe`` with no bodies."""
    lst = maybe.get(n)
    return lst is not None and any(rid != me for rid in lst)


def _held(ix: _Index, n: Cell, me: str, h: int) -> bool:
    """``_Ctx.held`` with no bodies: a robot is in or entering ``n``, or the last waiting robot other
    than us that claims it has priority over us."""
    if _robot_at(ix.occ, n, me, h):
        return True
    lst = ix.claims.get(n)
    if lst is None:
        return False
    for rid in reversed(lst):
        if rid != me:
            return robot_order(rid) < robot_order(me)
    return False
