"""The planner's fast path (``Planner``'s ``FastPath`` part): a tick, or a run of ticks, that is a plain
step straight on with nothing felt but the wall on the right, planned without building a tick's view;
the same decisions as the full tick (``tests/agent/test_planner_fast.py``)."""

from __future__ import annotations

from collections.abc import Mapping

from misc_agent.planner.decision import Decision
from misc_agent.planner.neighbourhood import (
    _BOUNDARY,
    _DETOUR,
    _DIRS,
    _DONE_BYTE,
    _FORWARD,
    _LEFT,
    _ONLINE,
    _OPEN_BYTE,
    _PINCH,
    _PINCH_BYTE,
    _RIGHT,
    _RING,
    _RING_BIT_BACK,
    _RING_BYTES,
    _U0,
    _U1,
    _U2,
    _U3,
    _U4,
    _U5,
    _U6,
    _U7,
    _open_beside_data,
    _pinch_at,
    contacts_off_grid,
)
from misc_agent.planner.others import Others, _held, _Index, _maybe_at, _robot_at
from misc_mapstore.protocol.cells import STEPS, Cell
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN, Grid
from misc_mapstore.protocol.messages import Announce, Observation


class FastPath:
    """The fast path of ``Planner`` (its state is ``Planner``'s)."""

    def _fast_step(self, obs: Observation, grid: Grid, others: Mapping[str, Announce],
                   failed: frozenset[str] | set[str]) -> Decision | None:
        """``step`` for the common tick, with the same decision, writes and state, or None (nothing
        changed: ``step`` plans it in full).

        The common tick: no robot failed or ended (no bodies, ``_Ctx.permanent`` and the unsure
        cells empty), no bumper pressed but towards the grid's edge (``contacts_off_grid``) and no
        bump (``walls`` empty: nothing but the robot's own cell COVERED and its
        neighbours PLANNED is written, so ``_Ctx.raised`` stays False), no
        suspect and no trip (``_reopened`` and ``_follow_route`` are not reached), and the local rule
        finds a cell that no robot holds.  Then ``step`` builds a ``_Ctx`` only to answer these
        questions, and this answers them from the grid and the tick's ``_Index`` directly, in the
        same order: the hand-over, a turn's intent, ``_around`` (with ``_reopened_at``), the pocket,
        the hold, the phase and ``_is_gate``.  A one-cell pocket next to a proven wall
        (``leftover_first``), a held cell and a dead end go back to ``step``, before anything here is
        changed.  ``tests/agent/test_planner_fast.py`` checks both give the same over whole runs."""
        if failed or obs.bumped or (obs.contacts and not contacts_off_grid(self.rows, self.cols, obs.cell,
                                                                         obs.heading, obs.contacts)):
            return None
        view = Others.of(others, failed)
        if view.failed:
            return None
        t = self.fast_step(obs.tick, obs.cell, obs.heading, grid.data, view._index or view.index())
        return None if t is None else Decision(t[0], t[1], t[2], t[3], False, t[4])

    def fast_fields(self) -> tuple:
        """The fields ``fast_step`` changes, with ``gate_stack``'s length (it only appends to it)."""
        return self.tick, self.cell, self.heading, self.intent, self.waited, self.phase, len(self.gate_stack)

    def set_fast_fields(self, fields: tuple) -> None:
        """Put back what ``fast_fields`` returned (``gate_stack`` cut to its length then)."""
        self.tick, self.cell, self.heading, self.intent, self.waited, self.phase, gates = fields
        del self.gate_stack[gates:]

    def fast_step(self, tick: int, cell: Cell, h: int, data: bytes | bytearray, ix: _Index) -> tuple | None:
        """``step`` on a tick whose observation has no contact and no bump, where no robot failed or
        ended (``ix``: the tick's ``Others(..., failed=frozenset()).index()``, ``data``: the grid's
        cells), when it is the common tick (``_fast_step``): the decision's ``(action, writes, target,
        phase, events)`` (not a fallback; a tuple: a ``Decision`` costs more to build than the rest
        of a straight step's planning), or None, with nothing changed.
        It changes only the fields of ``fast_fields``.  Cells are read by flat index; two cells or
        more inside the border (``inner``) every cell it reads is on the grid."""
        if self.ended or self.suspects or self.route:
            return None
        me = self.robot
        r0, c0 = cell
        rows, cols = self.rows, self.cols
        i = r0 * cols + c0
        inner = 2 <= r0 < rows - 2 and 2 <= c0 < cols - 2
        flat = self._flat
        order, plan = flat[0][h], flat[1 if self.plan_right else 2][h]
        writes = [(r0, c0, COVERED)] if data[i] < COVERED else []
        for dr, dc, dj, _ in plan:  # sensing plans the UNKNOWN ones of these neighbours
            if (inner or (0 <= r0 + dr < rows and 0 <= c0 + dc < cols)) and data[i + dj] == UNKNOWN:
                writes.append((r0 + dr, c0 + dc, PLANNED))
        phase = self.phase
        events = ()
        if phase == _BOUNDARY:
            fr, fc = r0 + STEPS[h][0], c0 + STEPS[h][1]
            if 0 <= fr < rows and 0 <= fc < cols and data[fr * cols + fc] == COVERED:
                front = (fr, fc)
                if front == self.start or any(c == front for rid, c in ix.starts if rid != me):
                    phase = _ONLINE
                    events = ("hand-over",)
        occ, claims = ix.occ, ix.claims
        # the local rule (``_decide``); a neighbour's state is data's, or PLANNED if planned now
        # (``_Ctx.val``: only UNKNOWN cells are planned, the own cell COVERED is not a neighbour)
        first = None
        intent = self.intent
        if intent is not None and abs(intent[0] - r0) + abs(intent[1] - c0) == 1 and (
                0 <= intent[0] < rows and 0 <= intent[1] < cols and data[intent[0] * cols + intent[1]] <= PLANNED):
            first = intent
            fj = intent[0] * cols + intent[1]
            fo = (_DIRS[(intent[0] - r0, intent[1] - c0)] - h) % 4
        else:
            opens = []  # (flat index, cell, heading offset)
            reopened = None
            for dr, dc, dj, o in order:  # ``_around``: right, front, left, back
                if not inner and not (0 <= r0 + dr < rows and 0 <= c0 + dc < cols):
                    continue
                j = i + dj
                v = data[j]
                if v <= PLANNED:
                    opens.append((j, (r0 + dr, c0 + dc), o))
                elif v == OBSTACLE:
                    n = (r0 + dr, c0 + dc)  # ``_reopened_at``: walls and bodies are empty here
                    if (j not in self.proven and not _robot_at(occ, n, me, h) and not _maybe_at(ix.maybe, n, me)
                            and (i, j) not in self.blocked_edges):
                        if reopened is not None:
                            return None  # a second one to take back: ``_around`` makes it a suspect
                        reopened = (j, n, o)
            if reopened is not None:
                fj, first, fo = reopened
            elif opens:
                fj, first, fo = opens[0]
                if self.leftover_first and self.proven:
                    return None  # ``_leftover_near`` may start a trip
                if self.pocket_first and len(opens) > 1:
                    for j, n, o in opens[1:]:
                        # ``_open_beside(n, cell)``: a neighbour of ``n`` other than the robot's cell
                        # uncovered (the tick's writes raise no neighbour of ``n`` above PLANNED)
                        if inner:
                            beside = ((j - cols != i and data[j - cols] <= PLANNED) or (j + 1 != i and data[j + 1] <= PLANNED)
                                      or (j + cols != i and data[j + cols] <= PLANNED)
                                      or (j - 1 != i and data[j - 1] <= PLANNED))
                        else:
                            beside = _open_beside_data(data, rows, cols, n, cell)
                        if not beside and not ((n in occ or n in claims) and _held(ix, n, me, h)):
                            fj, first, fo = j, n, o
                            break
        if first is None:
            return None  # a dead end
        if (first in occ or first in claims) and _held(ix, first, me, h):
            return None  # ``_contend``
        # commit: what ``step`` would have set
        self.tick = tick
        self.cell = cell
        self.heading = h
        self.intent = None
        self.waited = 0
        fr, fc = first
        if phase != _BOUNDARY:
            # an UNKNOWN cell is PLANNED in this tick's view if sensing planned it (front, right, left;
            # with ``plan_right`` off, left): ``fo``, its heading offset, says which it is
            if data[fj] == UNKNOWN and (fo == 2 or (fo != 3 and not self.plan_right)):
                phase = _DETOUR
            else:
                phase = _ONLINE
            if inner:  # ``_pinch_at`` inside the border
                t, b = fj - cols, fj + cols
                mask = (_U0[data[t - 1]] | _U1[data[t]] | _U2[data[t + 1]] | _U3[data[fj + 1]]
                        | _U4[data[b + 1]] | _U5[data[b]] | _U6[data[b - 1]] | _U7[data[fj - 1]])
                pinch = _PINCH[mask & ~_RING_BIT_BACK[(h + fo) % 4]]
            else:
                pinch = _pinch_at(data, rows, cols, first, cell)
            if pinch and first not in self.gate_stack:
                self.gate_stack.append(first)
                events = (*events, f"gate-set {fr},{fc}")
        self.phase = phase
        if fo == 0:
            action = _FORWARD
        else:
            self.intent = first
            action = _LEFT if fo == 3 else _RIGHT  # (right, or the first of two turns to face backwards)
        return action, tuple(writes), first, phase, events

    def fast_run(self, tick: int, cell: Cell, h: int, data: bytes | bytearray, ix: _Index,
                 n: int) -> tuple | None:
        """``fast_step`` for up to ``n`` ticks in a row from tick ``tick``, while each one is a plain
        step straight on (``FastForward``: most ticks of an open map are), on the assumption that every
        FORWARD moves (``GridWorld.clear_ahead``: the caller gives no more ticks than the robot can
        move with nothing felt).  Returns ``(m, target, phase, writes)`` for the m >= 1 ticks it
        planned (the last tick's target and phase; ``writes``: the grid writes of those m ticks merged,
        as ``(first flat index, stride, count, state)``, the stride positive), or None (no such tick:
        nothing changed).  The planner's fields are left where m ``fast_step`` calls leave them.

        A plain step straight on, in ``fast_step``'s terms: no intent, the right neighbour COVERED, the
        front open (so it is the first candidate: ``_around`` finds nothing to reopen when the left
        and back are not OBSTACLE either), the left no one-cell pocket (an open neighbour beside it),
        the back COVERED, the front no robot's cell or claim, not a GATE to set, inside the border
        (``inner``).  Exact without a tick-by-tick view of its own writes: in such a run a tick's
        reads see the earlier ticks' writes only as the cell behind COVERED (required) and the cells
        on the left as PLANNED where they were UNKNOWN (both uncovered for every test made)."""
        if (self.ended or self.suspects or self.route or self.intent is not None or not self.plan_right
                or (self.leftover_first and self.proven)):
            return None
        rows, cols = self.rows, self.cols
        r, c = cell
        if not (2 <= r < rows - 2 and 2 <= c < cols - 2):
            return None
        dr, dc = STEPS[h]
        lr, lc = STEPS[(h + 3) % 4]
        df, dl = dr * cols + dc, lr * cols + lc
        i0 = r * cols + c
        if data[i0 - df] != COVERED:
            return None  # (the back's tests, open or OBSTACLE, are left to ``fast_step``)
        # the ticks whose cell is inside the border (``inner``): the reads below stay on the grid
        m = min(n, rows - 2 - r if dr > 0 else r - 1 if dr < 0 else cols - 2 - c if dc > 0 else c - 1)

        def strip(o: int) -> bytes:
            """The cells at offset ``o`` of the run's m cells, in tick order."""
            a = i0 + o
            z = a + m * df
            return data[a:z if z >= 0 else None:df]

        # each test's first tick that fails it ends the run there (the strips shrink with m)
        s = strip(-dl)  # the right: COVERED
        m = len(s) - len(s.lstrip(b"\3"))
        k = strip(df).translate(_DONE_BYTE).find(1)  # the front: open
        if k >= 0:
            m = k
        k = strip(dl).find(OBSTACLE)  # the left: nothing to reopen
        if k >= 0:
            m = k
        if m and self.pocket_first:  # the left: no one-cell pocket (open, nothing open beside it)
            x = (int.from_bytes(strip(dl).translate(_OPEN_BYTE), "big") & int.from_bytes(strip(dl + df).translate(_DONE_BYTE), "big")
                 & int.from_bytes(strip(dl - df).translate(_DONE_BYTE), "big") & int.from_bytes(strip(2 * dl).translate(_DONE_BYTE), "big"))
            if x:
                m = x.to_bytes(m, "big").find(1)
        if m:
            # the front: no robot's cell or claim (those in the run's column or row)
            if dr:
                for hr in ix.held_lines()[1].get(c, ()):
                    k = (hr - r) * dr - 1
                    if 0 <= k < m:
                        m = k
            else:
                for hc in ix.held_lines()[0].get(r, ()):
                    k = (hc - c) * dc - 1
                    if 0 <= k < m:
                        m = k
        boundary = self.phase == _BOUNDARY
        if m and not boundary:  # the front: no GATE to set (``_pinch_at``, the cell behind it left out)
            x = 0
            for bit, (ar, ac) in enumerate(_RING):
                if ar != -dr or ac != -dc:
                    x |= int.from_bytes(strip(df + ar * cols + ac).translate(_RING_BYTES[bit]), "big")
            if x:
                pinch = x.to_bytes(m, "big").translate(_PINCH_BYTE)
                k = pinch.find(1)
                gates = self.gate_stack
                while k >= 0:
                    if (r + (k + 1) * dr, c + (k + 1) * dc) not in gates:
                        m = k
                        break
                    k = pinch.find(1, k + 1)
        if m == 0:
            return None
        i = i0 + m * df
        r, c = r + m * dr, c + m * dc
        self.tick = tick + m - 1
        self.cell = (r - dr, c - dc)
        self.heading = h
        self.waited = 0
        if not boundary:
            self.phase = _ONLINE
        # own cells COVERED (the first one if it was not), the cells in front PLANNED (but the last
        # one's covered the tick after), the left ones PLANNED where UNKNOWN
        step_ = abs(df)
        lo = min(i0, i - df) if data[i0] < COVERED else min(i0 + df, i - df)
        count = m if data[i0] < COVERED else m - 1
        writes = []
        if count:
            writes.append((lo, step_, count, COVERED))
        writes.append((min(i0 + dl, i - df + dl), step_, m, PLANNED))
        if data[i] == UNKNOWN:
            writes.append((i, step_, 1, PLANNED))
        return m, (r, c), self.phase, writes
