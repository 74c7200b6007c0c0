"""What the rules read around one cell, as constants and small pure tests: the phases as plain
strings, headings and the right-hand rule's candidate order, the 8-neighbourhood ring and its byte
tables (the pinch test that finds GATE cells), the grid edge felt, the ring mask of a border cell,
and the yield test (``_someone_nearer``; ``RivalIndex`` asks it at many cells for one robot)."""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Mapping

from misc_mapstore.protocol.cells import STEPS, Cell, robot_order
from misc_mapstore.protocol.lattice import PLANNED
from misc_mapstore.protocol.messages import Action, Phase

# phase names as plain strings (an enum's .value is a slow descriptor on the hot path)
_BOUNDARY = Phase.BOUNDARY.value
_DETOUR = Phase.DETOUR.value
_DONE = Phase.DONE.value
_FALLBACK = Phase.FALLBACK.value
_ONLINE = Phase.ONLINE.value
_STOPPED = Phase.STOPPED.value
_TO_GATE = Phase.TO_GATE.value
_TO_PLANNED = Phase.TO_PLANNED.value
_WAITING = Phase.WAITING.value
_IDLE_PHASES = frozenset((_WAITING, _DONE, _STOPPED))
# (the members as module constants: an enum class attribute is a slow lookup on the hot path)
_FORWARD, _LEFT, _RIGHT, _STOP = Action.FORWARD, Action.LEFT, Action.RIGHT, Action.STOP
_DIRS = {d: h for h, d in enumerate(STEPS)}  # a unit step -> its heading
_SIDE_OFFSET = {"front": 0, "right": 1, "back": 2, "left": 3}
# candidate order for the right-hand rule, as heading offsets: right, front, left, back
_ORDER = (1, 0, 3, 2)
# 8-neighbourhood ring, clockwise from north-west (for the local cut test)
_RING = ((-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1))


def _edge_runs(ring: list[bool] | tuple[bool, ...]) -> int:
    """Number of 4-connected pieces among the uncovered edge cells of the 8-ring (corners link)."""
    edges = [ring[1], ring[3], ring[5], ring[7]]  # N, E, S, W
    corners = [ring[2], ring[4], ring[6], ring[0]]  # NE, SE, SW, NW: corner i joins edge i and i+1
    if not any(edges):
        return 0
    parent = list(range(4))

    def find(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(4):
        j = (i + 1) % 4
        if edges[i] and edges[j] and corners[i]:
            parent[find(i)] = find(j)
    return len({find(i) for i in range(4) if edges[i]})


# is the 8-ring (bit k: ``_RING[k]`` uncovered) a pinch?  All 256 rings, computed once
_PINCH = tuple(_edge_runs(tuple(bool(m >> k & 1) for k in range(8))) >= 2 for m in range(256))
# the ring bit of each offset; the bytes NW N NE W E SW S SE (0/1: uncovered) read little-endian as
# an int -> the ring mask
_RING_BIT = {d: 1 << k for k, d in enumerate(_RING)}
# by a cell's state, ring bit k if that state is uncovered (``_U0[v] | ... | _U7[v']``: a ring's mask)
_U0, _U1, _U2, _U3, _U4, _U5, _U6, _U7 = (tuple((1 << k) if v <= PLANNED else 0 for v in range(256)) for k in range(8))
# per heading, the steps to the neighbours in candidate order, and to the ones sensing plans
_ORDER_STEPS = tuple(tuple(STEPS[(h + off) % 4] for off in _ORDER) for h in range(4))
_PLAN_STEPS = tuple(tuple(STEPS[(h + off) % 4] for off in (3, 1, 0)) for h in range(4))
_PLAN_STEPS_LEFT = tuple((STEPS[(h + 3) % 4],) for h in range(4))
_PLANNED_NOW = (3, 1, 0)  # the heading offsets of ``_PLAN_STEPS``: left, right, front
# by the heading of a step, the ring bit of the cell it came from (``_RING_BIT`` of the step back)
_RING_BIT_BACK = tuple(_RING_BIT[(-dr, -dc)] for dr, dc in STEPS)
# ``Planner.fast_run``'s tests on strips of cells (bytes.translate): by a state, 1 if it is done (above
# PLANNED), 1 if it is open, ring bit k if it is uncovered; by a ring's mask, 1 if it is a pinch
_DONE_BYTE = bytes(1 if v > PLANNED else 0 for v in range(256))
_OPEN_BYTE = bytes(1 if v <= PLANNED else 0 for v in range(256))
_RING_BYTES = tuple(bytes((1 << k) if v <= PLANNED else 0 for v in range(256)) for k in range(8))
_PINCH_BYTE = bytes(1 if _PINCH[m] else 0 for m in range(256))


def _flat_steps(cols: int) -> tuple:
    """Per heading, the neighbours as (dr, dc, flat offset, heading offset): in candidate order
    (``_ORDER``), the ones sensing plans (``_PLAN_STEPS``), and with ``plan_right`` off."""
    def steps(offsets):
        return tuple(tuple((*STEPS[(h + o) % 4], STEPS[(h + o) % 4][0] * cols + STEPS[(h + o) % 4][1], o)
                           for o in offsets) for h in range(4))
    return steps(_ORDER), steps(_PLANNED_NOW), steps((3,))


def contacts_off_grid(rows: int, cols: int, cell: Cell, heading: int, contacts) -> bool:
    """Does every bumper side in ``contacts`` (felt at rest in ``cell`` facing ``heading``) face off the
    grid?  Such a wall is the grid's edge, no cell: ``step`` ignores it (nothing written, nothing in
    ``_Ctx.walls``), so the tick is the common one as if nothing were felt."""
    r, c = cell
    for side in contacts:
        off = _SIDE_OFFSET.get(side)
        if off is None:
            continue  # (``step`` ignores it too)
        dr, dc = STEPS[(heading + off) % 4]
        if 0 <= r + dr < rows and 0 <= c + dc < cols:
            return False
    return True


def _open_beside_data(data, rows: int, cols: int, n: Cell, but: Cell) -> bool:
    """``_open_beside`` where no wall is felt, no body is known and the tick's writes are the robot's own
    cell COVERED (``but``) and UNKNOWN cells PLANNED: is a neighbour of ``n`` other than ``but`` uncovered?"""
    r0, c0 = n
    for dr, dc in STEPS:
        r, c = r0 + dr, c0 + dc
        if 0 <= r < rows and 0 <= c < cols and (r, c) != but and data[r * cols + c] <= PLANNED:
            return True
    return False


def _pinch_at(data, rows: int, cols: int, n: Cell, me: Cell) -> bool:
    """``Planner._is_gate(n)`` outside the boundary phase where no wall is felt and the tick's writes
    raise nothing but the robot's own cell ``me`` (COVERED, never part of the ring's uncovered cells)."""
    r0, c0 = n
    mr, mc = me
    if 0 < r0 < rows - 1 and 0 < c0 < cols - 1:
        b = r0 * cols + c0
        t, s = b - cols, b + cols
        mask = (_U0[data[t - 1]] | _U1[data[t]] | _U2[data[t + 1]] | _U3[data[b + 1]]
                | _U4[data[s + 1]] | _U5[data[s]] | _U6[data[s - 1]] | _U7[data[b - 1]])
        k = _RING_BIT.get((mr - r0, mc - c0))
        if k is not None:
            mask &= ~k
        return _PINCH[mask]
    return _PINCH[_border_ring_mask(data, {}, (), rows, cols, n, me)]


def _border_ring_mask(data, pending: Mapping[int, int], walls, rows: int, cols: int, n: Cell, me: Cell) -> int:
    """The ring of ``n`` as ``_PINCH``'s mask (bit k: ``_RING[k]`` uncovered) where ``n`` is on the grid's
    border (the cells off the grid count as done), with the tick's ``pending`` raises, the ``walls`` felt
    and the robot's own cell ``me`` taken out: ``Planner._is_gate`` and ``_pinch_at`` (none pending, no
    walls) both."""
    r0, c0 = n
    mr, mc = me
    mask = 0
    bit = 1
    for dr, dc in _RING:
        r, c = r0 + dr, c0 + dc
        if 0 <= r < rows and 0 <= c < cols and (r != mr or c != mc):
            i = r * cols + c
            v = data[i]
            if pending:
                pv = pending.get(i)
                if pv is not None and pv > v:
                    v = pv
            if v <= PLANNED and not (walls and (r, c) in walls):
                mask |= bit
        bit <<= 1
    return mask


def _someone_nearer(cell: Cell, here: Cell, rivals: list[tuple[str, Cell]], me: str, slack: float = 1.0) -> bool:
    """Is a robot at work nearer to ``cell`` than we are (Manhattan both, ties to the lower id)?

    Both robots judge by the same measure on the same announcements, so exactly one of them keeps
    a contested cell: nobody yields a cell to a robot that yields it back."""
    mine = abs(here[0] - cell[0]) + abs(here[1] - cell[1])
    for rid, pos in rivals:
        dm = (abs(pos[0] - cell[0]) + abs(pos[1] - cell[1])) * slack
        if dm < mine or (dm == mine and robot_order(rid) < robot_order(me)):
            return True
    return False


class RivalIndex:
    """``_someone_nearer(cell, here, rivals, me, slack)`` for one robot at ``here`` and its ``rivals``,
    asked at many cells: the rivals sorted by their distance to ``here``.  A rival nearer to ``cell``
    than we are (d(rival, cell) * slack <= mine, mine = d(here, cell)) is within mine + mine / slack of
    ``here`` (triangle inequality), so a question reads only the rivals that near (plus one of margin)
    and makes the same test on each (ties to the lower id): the same answer as the loop over all of
    them.  The rival that was nearer at the last cell asked is tried first (the next cell a search asks
    about is often beside it): an answer of True is found sooner, never another answer.  A ``slack``
    under ``1e-6`` (or not finite) asks the loop."""

    __slots__ = ("rivals", "me", "slack", "here", "dist", "entries", "loop", "last")

    def __init__(self, rivals: list[tuple[str, Cell]], me: str, here: Cell, slack: float = 1.0) -> None:
        self.rivals, self.me, self.here, self.slack = rivals, me, here, slack
        self.loop = not (1e-6 <= slack < float("inf"))
        mine = robot_order(me)
        hr, hc = here
        es = sorted((abs(r - hr) + abs(c - hc), r, c, robot_order(rid) < mine) for rid, (r, c) in rivals) \
            if not self.loop else []
        self.dist = [e[0] for e in es]
        self.entries = [e[1:] for e in es]  # (row, column, lower id), nearest to ``here`` first
        self.last = 0  # the entry that was nearer at the last cell asked (0 at first)

    def nearer(self, cell: Cell) -> bool:
        """``_someone_nearer(cell, here, rivals, me, slack)``."""
        if self.loop:
            return _someone_nearer(cell, self.here, self.rivals, self.me, self.slack)
        r0, c0 = cell
        mine = abs(self.here[0] - r0) + abs(self.here[1] - c0)
        slack = self.slack
        entries = self.entries
        if entries:
            r, c, lower = entries[self.last]
            dm = (abs(r - r0) + abs(c - c0)) * slack
            if dm < mine or (dm == mine and lower):
                return True
        for k in range(bisect_right(self.dist, mine + mine / slack + 1)):
            r, c, lower = entries[k]
            dm = (abs(r - r0) + abs(c - c0)) * slack
            if dm < mine or (dm == mine and lower):
                self.last = k
                return True
        return False


def _near_any(cell: Cell, goals: list[Cell], radius: int) -> bool:
    r, c = cell
    return any(abs(g[0] - r) + abs(g[1] - c) <= radius for g in goals)


def _dir(a: Cell, b: Cell) -> int:
    dr, dc = b[0] - a[0], b[1] - a[1]
    return STEPS.index((dr, dc))
