"""The MISC planner: a pure, deterministic state machine (no I/O).

``Planner.step(observation, grid, others, failed) -> Decision``: one action and the map writes it
implies.  The same object runs inside the in-process grid engine and inside the misc-agent process;
there is only one planner.

How it reads the paper (sections 2-4) on the shared lattice UNKNOWN < PLANNED < OBSTACLE < COVERED:

- Sensing.  The robot's own cell is COVERED; a bumper pressed at rest (or a front bump that aborted
  a move) marks that neighbour OBSTACLE unless another robot is, or is about to be, there (a robot
  contact is never written as a wall).  Free neighbours still UNKNOWN are PLANNED: the left one as in
  the paper ("the next ring"), and also the right and front ones, so that no pocket on the right of
  a path is left unplanned (ALGORITHM-NOTES: this removed the unplanned pockets at no cost).
- Boundary exploration and online coverage are one rule: keep what is done (COVERED, OBSTACLE, a
  failed robot) on the right and walk the edge of what is not.  Candidates are tried right, front,
  left, back.  On the first ring the right is the wall (boundary exploration); when the robot reaches
  a cell a robot has covered (the initial position of the robot ahead, or its own start) the front
  is COVERED and the front-left ring planned by the robot ahead takes over: the hand-over.  From then
  on the right is the ring covered by the robot ahead, and the robot plans the next ring on its left
  for the robot behind.  Round an unknown obstacle the same rule is the right-hand detour: the bumped
  cell becomes OBSTACLE and the robot walks round it until a PLANNED cell is in front again.  One
  exception to the order: a one-cell pocket beside the robot (open, no other way in) is taken first,
  one step in and one back, rather than left for a trip later (``pocket_first``); so is a PLANNED cell
  two steps away behind a covered neighbour that no ring will pass (every other neighbour done, one of
  them proved blocked by this robot's bumper: planned beside a wall found by bumping), ``leftover_first``.
- GATE cells (Definition 1, as it works on real maps): a cell about to be entered whose uncovered
  neighbourhood falls apart into two or more pieces when it is covered is a pinch, a one-cell-wide
  planned strip at an entrance.  The robot pushes it on its own GATE stack, finishes the side it is
  on, then returns to its GATEs in reverse order.  ``policy="paper"`` stops a robot that finds no
  planned cell at its GATE while another robot is at work (the paper's rule, which also says at
  least one robot goes on); ``policy="rejoin"`` sends it to the nearest work instead, and does work
  nearer than its top GATE's side first (the GATE stays on the stack).
- T-shaped dead ends: with no candidate around it the robot goes to the nearest PLANNED cell of the
  shared map by a shortest path over known free cells.  Two robots meeting head-on settle it by id:
  the lower id keeps the cell, the other steps aside or looks for other work.
- Coming back to its own trail through a one-cell door on the first ring, the robot keeps what is
  covered on its right and spirals into that room (the door side is done first, as with a GATE)
  rather than walking the boundary out again (measured: the literal walk-back repeats more).
- Completeness beyond the paper: a robot ends only when no PLANNED cell and no frontier (an UNKNOWN
  cell next to a COVERED one, not known to be blocked) is reachable in its map.  A bump proves a move
  blocked, not always the cell (geometry may stand in the corridor between the two cells, e.g. a wall's
  end): a cell a robot marks OBSTACLE by a bump while a COVERED neighbour never tried it (it was open
  when a robot stood there) is a suspect; the robot tries it from that side (``_reopened``) when the
  side is nearer than its next work or before it ends, unless another robot stands there first (a suspect
  put aside, no known way leading to its side or another robot on it, is tried again before the robot
  ends, if still OBSTACLE: ``deferred``).  Moves made to reach
  a frontier, or to rejoin work where the paper would have stopped, are flagged ``fallback``.
- Robots ahead: a robot never races another for the same work.  A target that a robot at work is
  nearer to (Manhattan, ties to the lower id: both judge alike, so exactly one keeps it), or that
  lies within ``reserve_radius`` of the goal another robot is travelling to (``Announce.goal``), is
  left to it; so is work nearer to the goal another robot is travelling to than to us
  (``yield_goals``: it will be there first; without it a robot raced a robot on a trip).  A trip
  is priced against the time it saves: with L work cells in sight (PLANNED cells and UNKNOWN ones
  next to a known free cell, ``work_left``) and A robots at work, a robot d moves away joining them
  finishes in about (L + d) / (A + 1) ticks instead of L / A, a gain while d x A < L; the trip is
  not made when d x (A + 1) > ``trip_factor`` x L (2.0 by default: the cells in sight undercount
  the unexplored part; it was 0.25 over every UNKNOWN cell of the grid, which kept robots
  waiting).  With no work of its own a robot takes the far end of the largest share of work
  another robot has (``share_work``, ``_share``: work cells split by distance among the robots at
  work and itself; the robot with the most keeps the near part, this one takes the cell where it
  is least far behind, if its trip is shorter than half that share and no other waiting robot is
  nearer); otherwise it waits (looking again with a backoff) rather than crowd in behind another,
  and it resumes as soon as work falls to it, e.g. when the other robot stops or fails.
  (ALGORITHM-NOTES: trips to work another robot reaches first were a fifth of the repeated
  moves.)  ``trip_price="count"``, ``trip_factor=0.25``, ``share_work=False``,
  ``yield_goals=False`` is the planner before these rules.  ``yield_slack`` (default 1, off) makes
  a robot yield only to robots that many times nearer (measured: faster at K = 8, more
  repetition).  ``yield_by="path"`` (default ``"manhattan"``) judges "nearer" in the breadth-first
  search and in ``_share`` by shortest paths over the shared map's known free cells instead
  (``_Ctx.path_split``: one multi-source search from every robot and goal, shared data only, so
  robots still agree; run a level at a time with numpy, ``_walk_levels``), at the cost of a search
  over the whole known map each time a robot looks for work; ``own_work_bound`` leaves out the cells
  another robot is nearer to by path, so a robot with none of its own makes no further search, and
  the far-work search beyond ``SEARCH_LIMIT`` cells takes its candidates, nearest by Manhattan
  first, among the cells that are its own by path (README, "Team speed": better on most maps, worse
  on some built-ins).
- Trips priced against the work the robots at work have ahead of them (``trip_eta``, 1.25 by default;
  0 is the rule before it): a trip to work of its own that the price above refuses is made anyway
  when ``trip_eta`` x its length is shorter than the time the first robot at work would need to get
  there, its Manhattan distance plus its backlog, the work cells of its share (``_share``'s split)
  nearer to it than that cell (``_eta``): it covers those first.  The price assumes the work in sight
  is shared out evenly; a dead end that is nearest to an idle robot is not, and the robot at work
  would walk there after its own work (README, "Team speed").
  The margin keeps it from racing a robot nearly as near with little work ahead.  Not with
  ``policy="paper"``, whose decisions stay those before it.
- Work cheaper for a waiting robot (``free_work``, the default since session 11; False: the rule
  before it): with no work of its own and no
  share, a robot takes the work cell nearest to it by path when its way there is shorter than the
  cell's gap, the shortest way over COVERED cells from the cell to anything else that could cover it
  (another work cell outside the pocket of UNKNOWN and PLANNED cells the cell opens, a robot at work
  or a trip's goal, with a margin of 1.25, another waiting robot); a pocket beside a robot at work
  or a trip's goal stays theirs.  The team would walk at least the gap to cover it otherwise
  (``_free_work``; README, "Team speed").  Not with ``policy="paper"``.
- Robot contacts: a cell another robot is in, is entering, or claims (a waiting robot announces the
  cell it waits for) is held; the robot waits ``contact_patience`` ticks, then the lower-priority one
  of a head-on pair steps aside, and otherwise re-plans round the held cell for a while.  A failed
  robot's body is where it said it was, or where it was driving to: the planner learns which by
  bumping into it or passing the other cell.
"""

from __future__ import annotations

import heapq
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from misc_agent.gridindex import covered_components, flat_isin, frontier_mask, nearest, work_cells
from misc_mapstore.protocol.cells import STEPS, Cell, robot_order, step
from misc_mapstore.protocol.frozen import fast_init
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN, CellWrite, Grid
from misc_mapstore.protocol.messages import Action, Announce, Observation, Phase

POLICIES = ("rejoin", "paper")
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
# True (tests): the searches run even where a shortcut from ``gridindex`` answered, and must agree with it
_CHECK = False
# False (tests): ``Planner.step`` never takes ``_fast_step``, and plans every tick in full
_FAST = True
# ``free_work``: the most cells its searches (the nearest work cell, a cell's unexplored pocket) look at
FREE_SEARCH_LIMIT = 4000
# ``free_work``: a cell is taken when the way from a robot at work, a goal or other work is longer than this
# times the robot's own (from another waiting robot: longer at all), as ``trip_eta`` does not race one nearly as near
FREE_MARGIN = 1.25


@fast_init
@dataclass(frozen=True, slots=True)
class Decision:
    action: Action
    writes: tuple[CellWrite, ...]
    target: Cell | None
    phase: str
    fallback: bool = False
    events: tuple[str, ...] = ()


class Planner:
    """One robot's MISC planner."""

    def __init__(
        self,
        robot: str,
        rows: int,
        cols: int,
        *,
        start: Cell,
        policy: str = "rejoin",
        plan_right: bool = True,
        yield_work: bool = True,
        contact_patience: int = 3,
        reserve_radius: int = 2,
        trip_factor: float = 2.0,
        yield_slack: float = 1.0,
        share_work: bool = True,
        trip_price: str = "sight",
        yield_goals: bool = True,
        gate_shortcut: bool = True,
        pocket_first: bool = True,
        leftover_first: bool = True,
        yield_by: str = "manhattan",
        trip_eta: float = 1.25,
        free_work: bool = True,
    ) -> None:
        if policy not in POLICIES:
            raise ValueError(f"unknown policy {policy!r} (one of {', '.join(POLICIES)})")
        if trip_price not in ("sight", "count"):
            raise ValueError(f"unknown trip_price {trip_price!r} (sight or count)")
        if yield_by not in ("manhattan", "path"):
            raise ValueError(f"unknown yield_by {yield_by!r} (manhattan or path)")
        self.robot = robot
        self.rows = rows
        self.cols = cols
        self.start = start
        self.policy = policy
        self.plan_right = plan_right
        self.yield_work = yield_work
        self.contact_patience = contact_patience
        self.reserve_radius = reserve_radius
        self.trip_factor = trip_factor
        self.yield_slack = yield_slack
        self.share_work = share_work
        self.trip_price = trip_price
        self.yield_goals = yield_goals
        self.gate_shortcut = gate_shortcut
        self.pocket_first = pocket_first
        self.leftover_first = leftover_first
        self.yield_by = yield_by
        self.trip_eta = trip_eta
        self.free_work = free_work
        self._flat = _flat_steps(cols)  # the neighbours' flat offsets, for ``fast_step``
        self.phase: str = _BOUNDARY
        self.cell: Cell = start
        self.heading = 0
        self.gate_stack: list[Cell] = []
        self.route: list[Cell] = []  # cells still to enter on a trip, in order
        self.route_goal: Cell | None = None
        self.route_kind = ""  # "planned", "gate", "frontier", "rejoin"
        self.bodies: dict[str, Cell] = {}  # where failed robots' bodies are, once known
        self.blocked_edges: set[tuple[int, int]] = set()  # walls felt between two cells (flat indices)
        self._edges_from: dict[int, set[int]] | None = None  # the same by cell (edges_from)
        self._edges_n = 0
        self._edge_arrays: tuple[np.ndarray, np.ndarray] | None = None  # the same as arrays (edge_arrays)
        # (cell, side): a cell this robot marked OBSTACLE by a bump although a covered neighbour ``side``
        # had never tried it (it was open then): it is tried from there before this robot ends
        self.suspects: list[tuple[Cell, Cell]] = []
        # suspects put aside: no known way led to the side when tried (``_verify_route``), or another
        # robot stood on the side (it may have left before it saw the mark); tried again before this
        # robot ends, if still OBSTACLE and never tried from here (dropped for good, a run ended one
        # cell short)
        self.deferred: list[tuple[Cell, Cell]] = []
        # cells this robot's bumper proved blocked (Observation.bump_proof), flat indices: never tried again
        self.proven: set[int] = set()
        self._failed_at: dict[str, int] = {}  # tick at which a robot was first seen failed
        self.avoid: dict[Cell, int] = {}  # cells a robot held too long -> tick until which to avoid
        self.intent: Cell | None = None  # the cell a turn was for
        self.waited = 0  # consecutive ticks the wanted cell was held by another robot
        self.ended = False
        self.tick = 0
        self._idle_until = 0
        self._idle_backoff = 1

    # -- public ----------------------------------------------------------------------------------

    def edges_from(self) -> dict[int, set[int]]:
        """``blocked_edges`` by cell: i -> {j: (i, j) in blocked_edges} (a search looks a cell up once
        rather than each of its four edges).  Rebuilt when edges were added (they are never removed)."""
        ef = self._edges_from
        if ef is None or self._edges_n != len(self.blocked_edges):
            ef = {}
            for i, j in self.blocked_edges:
                ef.setdefault(i, set()).add(j)
            self._edges_from, self._edges_n = ef, len(self.blocked_edges)
        return ef

    def edge_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``blocked_edges`` as two arrays (i, j) of flat indices, rebuilt when edges were added."""
        ea = self._edge_arrays
        if ea is None or len(ea[0]) != len(self.blocked_edges):
            pairs = np.array(sorted(self.blocked_edges), dtype=np.int64).reshape(-1, 2)
            ea = self._edge_arrays = (pairs[:, 0], pairs[:, 1])
        return ea

    @property
    def gates(self) -> tuple[Cell, ...]:
        return tuple(self.gate_stack)

    def announce(self, decision: Decision) -> Announce:
        goal = self.route_goal if self.route else None
        return Announce(self.robot, self.start, self.cell, decision.target, self.heading, decision.phase,
                        decision.action == _FORWARD, goal)

    def step(
        self,
        obs: Observation,
        grid: Grid,
        others: Mapping[str, Announce],
        failed: frozenset[str] | set[str] = frozenset(),
    ) -> Decision:
        """Plan one tick: sense, write the map, choose one action."""
        if self.ended:
            return Decision(Action.STOP, (), None, self.phase)
        if _FAST:
            view = others if type(others) is Others and others.failed is failed else Others.of(others, failed)
            d = self._fast_step(obs, grid, view, failed)
            if d is not None:
                return d
            others = view  # (indexed once: ``_Ctx`` takes the same view)
        self.tick = obs.tick
        self.cell = cell = obs.cell
        self.heading = h = obs.heading
        for rid in failed:
            self._failed_at.setdefault(rid, obs.tick)
        ctx = _Ctx(self, grid, others, failed)
        events: list[str] = []
        if self.suspects:
            # another robot standing on a suspect's side tries it there (``_reopened``)
            there = {tuple(a.cell) for rid, a in others.items() if rid != self.robot and a is not None
                     and rid not in failed}
            if there:
                self.deferred.extend(s for s in self.suspects if s[1] in there and s not in self.deferred)
                self.suspects = [(n, m) for n, m in self.suspects if m not in there]

        # -- sensing: own cell, bumpers, planning the neighbours --------------------------------
        r0, c0 = cell
        cols = self.cols
        data, pending, writes = ctx.data, ctx.pending, ctx.writes
        i = r0 * cols + c0
        if data[i] < COVERED:  # ctx.write(cell, COVERED) with nothing pending yet
            pending[i] = COVERED
            writes.append((r0, c0, COVERED))
        walls = set()
        for side in obs.contacts:
            off = _SIDE_OFFSET.get(side)
            if off is None:
                continue
            n = step(cell, (h + off) % 4)
            if not ctx.in_bounds(n):
                continue  # the grid's edge: no cell there (as a flat index, (r, cols) would be (r + 1, 0))
            walls.add(n)
            if not ctx.is_robot(n):
                self._wall_towards(ctx, n)
                ctx.fixed_walls.add(n)
        if obs.bumped:
            # a front bump: a wall, unless a robot is (or may be) in that cell
            n = step(cell, h)
            rid = ctx.unsure.get(n)
            if rid is not None:
                a = others.get(rid)
                if self._failed_at.get(rid) == obs.tick and a is not None and a.target == n:
                    # both drove into ``n`` in the robot's last tick alive: both bumped, its body
                    # stayed in its own cell
                    body = a.cell
                else:
                    body = n  # it was the failed robot's body
                self.bodies[rid] = body
                ctx.permanent.add(body)
                ctx.add_robot_cell(body)
            if ctx.in_bounds(n) and not ctx.is_robot(n) and not ctx.is_maybe(n):
                walls.add(n)
                ctx.fixed_walls.add(n)
                self._wall_towards(ctx, n, bumped=True, proof=obs.bump_proof)
        ctx.walls = walls
        rows = self.rows
        for dr, dc in (_PLAN_STEPS if self.plan_right else _PLAN_STEPS_LEFT)[h]:
            r, c = r0 + dr, c0 + dc
            if 0 <= r < rows and 0 <= c < cols and (not walls or (r, c) not in walls):
                # val == UNKNOWN: nothing known and nothing pending (a pending write is above UNKNOWN);
                # then ctx.write(n, PLANNED)
                i = r * cols + c
                if data[i] == UNKNOWN and i not in pending:
                    pending[i] = PLANNED
                    writes.append((r, c, PLANNED))

        # -- hand-over: the robot reached a cell some robot started from -------------------------
        if self.phase == _BOUNDARY:
            front = step(cell, h)
            if ctx.in_bounds(front) and ctx.val(front) == COVERED and (
                front in ctx.starts or front == self.start
            ):
                self.phase = _ONLINE
                events.append("hand-over")

        action, target, fallback = self._decide(ctx, events)
        if action == _STOP:
            self.ended = True
        return Decision(action, tuple(ctx.writes), target, self.phase, fallback, tuple(events))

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
                elif v == OBSTACLE and reopened is None:
                    n = (r0 + dr, c0 + dc)  # ``_reopened_at``: walls and bodies are empty here
                    if (j not in self.proven and not _robot_at(occ, n, me, h) and not _maybe_at(ix.maybe, n, me)
                            and (i, j) not in self.blocked_edges):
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

    def _wall_towards(self, ctx: _Ctx, n: Cell, bumped: bool = False, proof: bool = False) -> None:
        """A wall between this cell and ``n``, felt at rest or bumped into.  The edge is remembered
        (``blocked_edges``: the searches never cross it) and the cell becomes OBSTACLE, except that a wall felt at rest
        towards a cell someone planned (from its free side) or stood on is a thin wall on the border:
        that one is kept to ourselves rather than erasing the plan.  A cell marked OBSTACLE wrongly
        (a thin wall, a robot taken for a wall) is taken back by a robot that feels no wall towards
        it from another side (``_reopened``)."""
        cols = self.cols
        i, j = self.cell[0] * cols + self.cell[1], n[0] * cols + n[1]
        self.blocked_edges.add((i, j))
        self.blocked_edges.add((j, i))
        if proof:
            # the bumper was pressed inside the cell's disc: the cell is blocked, nothing to try again
            self.proven.add(j)
            if self.suspects:
                self.suspects = [(a, m) for a, m in self.suspects if a != n]
            if self.deferred:
                self.deferred = [(a, m) for a, m in self.deferred if a != n]
        elif bumped and ctx.val(n) < OBSTACLE:
            # a bump tells that this move is blocked, not always that the cell is (geometry in the
            # corridor between the two cells, a wall's end): a covered neighbour of ``n`` that never
            # tried it (it was open when that robot stood there) tries it before this robot ends,
            # unless someone passes there first
            for dr, dc in STEPS:
                m = (n[0] + dr, n[1] + dc)
                if m != self.cell and ctx.in_bounds(m) and ctx.val(m) == COVERED and \
                        (m[0] * cols + m[1], j) not in self.blocked_edges and (n, m) not in self.suspects:
                    self.suspects.append((n, m))
        if bumped or ctx.val(n) < PLANNED:
            ctx.write(n, OBSTACLE)

    # -- deciding --------------------------------------------------------------------------------

    def _decide(self, ctx: _Ctx, events: list[str]) -> tuple[Action, Cell | None, bool]:
        cell, h = self.cell, self.heading
        # a trip in progress (to a PLANNED cell, a GATE, a frontier), unless a cell beside the robot
        # was marked OBSTACLE from another side although it is open from here: nobody else would come
        # for it, so it is covered now, on the way
        if self.route and self._reopened(ctx) is not None:
            self.route = []
        if self.route:
            res = self._follow_route(ctx, events)
            if res is not None:
                return res
        # the local rule: keep what is done on the right, walk the edge of what is not
        first = None
        intent, self.intent = self.intent, None
        r0, c0 = cell
        ix = ctx._ix  # (``ctx.held`` is surely False where no robot, body or claim is indexed: see ``may_hold``)
        if intent is not None and abs(intent[0] - r0) + abs(intent[1] - c0) == 1 and (
            ctx.is_open(intent)
        ):
            # finish the move a turn began (never spin in place where nothing is done yet)
            first = intent
        else:
            opens, reopened = self._around(ctx)
            if reopened is not None:
                # a cell someone marked OBSTACLE from another side, free from here: cover it now (no
                # one else would come for it)
                first = reopened
            elif opens:
                first = opens[0]
                if self.leftover_first and self.proven:  # (only beside walls this robot proved by bumping)
                    near = self._leftover_near(ctx)
                    if near is not None:
                        self._start_route(near, "planned")
                        res = self._follow_route(ctx, events)
                        if res is not None:
                            return res
                if self.pocket_first and len(opens) > 1:
                    # a one-cell pocket beside the robot (open, with no other way in) would be left
                    # for a trip later: take it now, one step in and one back
                    for n in opens[1:]:
                        if not _open_beside(ctx, n, cell) and not ctx.held(n):
                            first = n
                            break
        if first is not None and (first in ix.occ or first in ix.claims or first in ctx._xrobot) and ctx.held(first):
            res = self._contend(ctx, first)
            if res is not None:
                return res
            # patience is over: the cell is the other robot's; walk on as if it were done
            first = None
            for off in _ORDER:
                n = step(cell, (h + off) % 4)
                if ctx.is_open(n) and not ctx.held(n):
                    first = n
                    break
        if first is not None:
            self.waited = 0
            fr, fc = first
            if self.phase != _BOUNDARY:
                self.phase = _DETOUR if ctx.val(first) == UNKNOWN else _ONLINE
                if self._is_gate(ctx, first) and first not in self.gate_stack:
                    self.gate_stack.append(first)
                    events.append(f"gate-set {fr},{fc}")
            # self._go(first), inline
            d = _DIRS[(fr - r0, fc - c0)]
            if d == h:
                return _FORWARD, first, False
            self.intent = first
            return (_LEFT if d == (h + 3) % 4 else _RIGHT), first, False
        # dead end: GATEs first (reverse order), then the nearest work
        return self._dead_end(ctx, events)

    def _around(self, ctx: _Ctx) -> tuple[list[Cell], Cell | None]:
        """The neighbours in candidate order that are open (``ctx.is_open``), and the first one
        ``_reopened`` takes back (or None): one pass, each cell's state read once."""
        r0, c0 = self.cell
        rows, cols = self.rows, self.cols
        data, pending, walls, permanent = ctx.data, ctx.pending, ctx.walls, ctx.permanent
        opens = []
        reopened = None
        for dr, dc in _ORDER_STEPS[self.heading]:
            r, c = r0 + dr, c0 + dc
            if not (0 <= r < rows and 0 <= c < cols):
                continue
            j = r * cols + c
            v = data[j]
            if pending:
                pv = pending.get(j)
                if pv is not None and pv > v:
                    v = pv
            if v <= PLANNED:
                n = (r, c)
                if not ((walls and n in walls) or (permanent and n in permanent)):
                    opens.append(n)
            elif v == OBSTACLE and reopened is None:
                reopened = self._reopened_at(ctx, (r, c), j)
        return opens, reopened

    def _reopened(self, ctx: _Ctx) -> Cell | None:
        """A neighbour the shared map says is OBSTACLE although this robot feels no wall towards it
        and never bumped into it from here: the mark came from another side (a thin wall on that
        border, or a robot taken for a wall).  Never a cell this robot's bumper proved blocked."""
        cols, rows = self.cols, self.rows
        r0, c0 = self.cell
        data, pending = ctx.data, ctx.pending
        for dr, dc in _ORDER_STEPS[self.heading]:
            r, c = r0 + dr, c0 + dc
            if not (0 <= r < rows and 0 <= c < cols):
                continue
            j = r * cols + c
            v = data[j]  # ctx.val(n), inline
            if v == COVERED:
                continue
            if pending:
                pv = pending.get(j)
                if pv is not None and pv > v:
                    v = pv
            if v != OBSTACLE:
                continue
            n = self._reopened_at(ctx, (r, c), j)
            if n is not None:
                return n
        return None

    def _reopened_at(self, ctx: _Ctx, n: Cell, j: int) -> Cell | None:
        """``n`` (flat index ``j``), a neighbour OBSTACLE in this tick's view: ``n`` if it is one
        ``_reopened`` takes back, else None."""
        if (n not in ctx.walls and n not in ctx.permanent and j not in self.proven
                and not ctx.is_robot(n) and not ctx.is_maybe(n)
                and (self.cell[0] * self.cols + self.cell[1], j) not in self.blocked_edges):
            return n
        return None

    def _contend(self, ctx: _Ctx, n: Cell) -> tuple[Action, Cell | None, bool] | None:
        """The cell we want is held by another robot: wait a little; the lower-priority robot of a
        head-on pair steps aside.  None when patience is over (treat the cell as taken)."""
        if self.waited < self.contact_patience:
            self.waited += 1
            return Action.WAIT, n, False
        holder = ctx.holder(n)
        if holder is not None and robot_order(holder) < robot_order(self.robot):
            a = ctx.others.get(holder)
            wants_mine = a is not None and a.target is not None and tuple(a.target) == self.cell
            if wants_mine:
                # head-on with a robot that has priority: get out of its way
                for off in _ORDER:
                    m = step(self.cell, (self.heading + off) % 4)
                    if m != n and ctx.can_enter(m) and not ctx.held(m):
                        self.route = []
                        self.waited = 0
                        return self._go(m), m, False
        if self.waited < 4 * self.contact_patience:
            self.waited += 1
            if self.waited > self.contact_patience + 1:
                self.avoid[n] = self.tick + 4 * self.contact_patience
                return None
            return Action.WAIT, n, False
        self.waited = 0
        self.avoid[n] = self.tick + 4 * self.contact_patience  # re-plan round it for a while
        return None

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
            if _CHECK:
                found = ctx.nearest_work(self.yield_work, avoid_robots=self.waited > 0)
                if found is not None and not len(found[0]) * (len(ctx.active_pos) + 1) > limit:
                    raise AssertionError(f"own_work_bound too high: a trip of {len(found[0])} was found")
        else:
            goal = ctx.nearest_work(self.yield_work, avoid_robots=self.waited > 0,
                                    refused=(len(ctx.active_pos) + 1, limit) if priced else None)
            if goal is not None and priced and len(goal[0]) * (len(ctx.active_pos) + 1) > limit:
                goal = None
        if goal is None and priced and self.trip_eta > 0 and self.policy == "rejoin" and \
                ctx.own_work_bound(self.yield_work) < float("inf") and (most := self._eta_most(ctx)) > 0:
            # priced out, but no robot at work would be there soon (it has other work ahead of it):
            # the trip shortens the run rather than racing that robot; take it
            found = ctx.nearest_work(self.yield_work, avoid_robots=self.waited > 0,
                                     refused=(self.trip_eta, most) if most < float("inf") else None)
            if found is not None and self.trip_eta * len(found[0]) < self._eta(ctx, found[0][-1]):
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
        work = set(split[0].tolist())
        cols, rows = self.cols, self.rows
        south, last = rows * cols - cols, cols - 1
        st = ctx.merged()
        edges = self.edges_from()
        # the nearest work cell by path (breadth-first, bounded)
        block = ctx._blocked(self.waited > 0)
        s = self.cell[0] * cols + self.cell[1]
        prev = {s: -1}
        q = deque([s])
        target = -1
        while q and target < 0 and len(prev) < FREE_SEARCH_LIMIT:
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
        if target < 0:
            return None
        path = ctx._unwind(prev, target)
        d = len(path)
        # the target's piece: the work cells joined to it by a 4-connected run of UNKNOWN and PLANNED
        # cells (a pocket not yet explored, with every way into it), bounded
        seen = {target}
        todo = [target]
        while todo and len(seen) < FREE_SEARCH_LIMIT:
            i = todo.pop()
            c = i % cols
            for j, ok in ((i - cols, i >= cols), (i + 1, c != last), (i + cols, i < south), (i - 1, c != 0)):
                if ok and j not in seen and (st[j] <= PLANNED or j in work):
                    seen.add(j)
                    todo.append(j)
        # a robot at work beside the pocket, or a trip into it, covers its way there: left to it
        for r, c in [pos for _, pos in rivals]:
            i = r * cols + c
            if i in seen or any(j in seen for j in (i - cols, i + 1, i + cols, i - 1)):
                return None
        if any(r * cols + c in seen for r, c in ctx.goals):
            return None
        sources = work - seen
        points = [pos for _, pos in rivals] + list(ctx.goals)
        sources.update(r * cols + c for r, c in points if 0 <= r < rows and 0 <= c < cols)
        waiting = {a.cell[0] * cols + a.cell[1] for rid, a in ctx.others.items()
                   if rid != self.robot and a is not None and a.phase == _WAITING and rid not in self._failed_at}
        waiting -= sources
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
                if j in sources or (g <= d and j in waiting):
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
        cols = self.cols
        w = work_cells(ctx.grid)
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

    def _leftover_near(self, ctx: _Ctx) -> list[Cell] | None:
        """A PLANNED cell two steps away, behind a covered neighbour, that no ring will pass: all its
        other neighbours are done (COVERED or OBSTACLE) or off the map, one of them a cell this robot's
        bumper proved blocked.  Such cells are planned beside walls that are found by bumping (walls off
        the cell grid: a robot plans its neighbours before it knows they are blocked); left, each one is
        a trip back later, now it is a step there and back.  Beside walls felt at rest it measured worse
        (the robot often passes there again anyway), so it is not taken there."""
        cell = self.cell
        rows, cols = self.rows, self.cols
        i = cell[0] * cols + cell[1]
        for dr, dc in _ORDER_STEPS[self.heading]:
            m = (cell[0] + dr, cell[1] + dc)
            if not ctx.can_enter(m) or ctx.val(m) != COVERED or ctx.held(m) or \
                    (i, m[0] * cols + m[1]) in self.blocked_edges:
                continue
            for er, ec in STEPS:
                n = (m[0] + er, m[1] + ec)
                if n == cell or not (0 <= n[0] < rows and 0 <= n[1] < cols):
                    continue
                if ctx.val(n) != PLANNED or not ctx.is_open(n) or ctx.held(n):
                    continue
                if (m[0] * cols + m[1], n[0] * cols + n[1]) in self.blocked_edges:
                    continue
                alone, bumped = True, False
                for fr, fc in STEPS:
                    o = (n[0] + fr, n[1] + fc)
                    if o != m and 0 <= o[0] < rows and 0 <= o[1] < cols:
                        if ctx.val(o) < OBSTACLE:
                            alone = False
                            break
                        bumped = bumped or (o[0] * cols + o[1]) in self.proven
                if alone and bumped:
                    return [m, n]
        return None

    def _verify_route(self, ctx: _Ctx) -> tuple[list[Cell], str] | None:
        """The way to the nearest covered side of a cell this robot marked OBSTACLE by a bump that was
        never tried from there; on arrival ``_reopened`` tries it (it is entered, or bumped into).
        Suspects that are settled (the cell covered, the side tried or felt) or out of reach go."""
        cols = self.cols
        keep = []
        for n, m in self.suspects:
            if ctx.val(n) == OBSTACLE and (m[0] * cols + m[1], n[0] * cols + n[1]) not in self.blocked_edges \
                    and n not in ctx.permanent:
                keep.append((n, m))
        self.suspects = keep
        while self.suspects:
            sides = {m for _, m in self.suspects}
            if self.cell in sides:
                # here already and ``_reopened`` did not try it (another robot holds it): later
                sides.discard(self.cell)
                if not sides:
                    return None
            path = ctx.path_to(sides, avoid_robots=self.waited > 0)
            if path:
                return path, "verify"
            self.deferred.extend(s for s in self.suspects if s[1] != self.cell and s not in self.deferred)
            self.suspects = [(n, m) for n, m in self.suspects if m == self.cell]
        return None

    def _start_route(self, path: list[Cell], kind: str) -> None:
        self.route = path
        self.route_goal = path[-1]
        self.route_kind = kind

    def _follow_route(self, ctx: _Ctx, events: list[str]) -> tuple[Action, Cell | None, bool] | None:
        cell = self.cell
        while self.route and self.route[0] == cell:
            self.route.pop(0)
        goal = self.route_goal
        if not self.route or goal is None:
            self.route = []
            return None
        # the goal was taken by someone else, or became an obstacle: re-plan
        if self.route_kind not in ("gate", "verify") and ctx.val(goal) >= OBSTACLE:
            self.route = []
            return None
        nxt = self.route[0]
        if abs(nxt[0] - cell[0]) + abs(nxt[1] - cell[1]) != 1 or not ctx.can_enter(nxt):
            self.route = []
            return None
        if ctx.held(nxt):
            res = self._contend(ctx, nxt)
            if res is not None:
                return res
            self.route = []
            return None
        self.waited = 0
        fallback = self.route_kind in ("frontier", "rejoin", "verify")
        return self._go(nxt), nxt, fallback

    def _go(self, n: Cell) -> Action:
        h = self.heading
        c = self.cell
        d = _DIRS[(n[0] - c[0], n[1] - c[1])]
        if d == h:
            return _FORWARD
        if d == (h + 3) % 4:
            return _LEFT
        return _RIGHT  # right, or the first of two turns to face backwards

    def _is_gate(self, ctx: _Ctx, n: Cell) -> bool:
        """Is ``n`` a pinch: does covering it split the uncovered cells around it into pieces?"""
        if self.phase == _BOUNDARY:
            return False
        r0, c0 = n
        mr, mc = self.cell
        rows, cols = ctx.rows, ctx.cols
        data, pending, walls = ctx.data, ctx.pending, ctx.walls
        if 0 < r0 < rows - 1 and 0 < c0 < cols - 1:
            # inside the border: the ring's eight states (bit k: ``_RING[k]`` uncovered), then this
            # tick's raises, the walls felt and the robot's own cell
            b = r0 * cols + c0
            t, s = b - cols, b + cols
            mask = (_U0[data[t - 1]] | _U1[data[t]] | _U2[data[t + 1]] | _U3[data[b + 1]]
                    | _U4[data[s + 1]] | _U5[data[s]] | _U6[data[s - 1]] | _U7[data[b - 1]])
            if ctx.raised:  # (a raise of the robot's own cell alone needs no look: its bit is cleared below)
                for i, v in pending.items():
                    if v > PLANNED:
                        k = _RING_BIT.get((i // cols - r0, i % cols - c0))
                        if k is not None:
                            mask &= ~k
            for r, c in walls:
                k = _RING_BIT.get((r - r0, c - c0))
                if k is not None:
                    mask &= ~k
            k = _RING_BIT.get((mr - r0, mc - c0))
            if k is not None:
                mask &= ~k
            return _PINCH[mask]
        return _PINCH[_border_ring_mask(data, pending, walls, rows, cols, n, self.cell)]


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


class _Ctx:
    """One tick's view: the replica grid plus this tick's own writes, and the other robots.

    The other robots come from the tick's shared ``_Index``; the sets a search needs
    (``robot_cells``, ``maybe_cells``, ``claims``, ``active_pos``, ``goals``, ``starts``) are built
    from it on first use, and the hot path asks ``is_robot`` / ``is_maybe`` / ``held`` instead."""

    __slots__ = ("p", "grid", "data", "cols", "rows", "pending", "writes", "walls", "fixed_walls", "_xrobot", "_xmaybe",
                 "permanent", "others", "unsure", "_work", "_ix", "_me", "_heading", "_rc", "_mc", "_claims",
                 "_active", "_goals", "_starts", "_goal_of", "_merged", "_owner", "_not_mine", "_bound",
                 "_bfs_depth", "raised")

    def __init__(self, p: Planner, grid: Grid, others: Mapping[str, Announce], failed) -> None:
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

    def _blocked(self, avoid_robots: bool) -> set[int]:
        cols = self.cols
        cells = self.permanent | self.felt_robots()
        if avoid_robots:
            cells = cells | self.robot_cells
        if self.p.avoid:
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
        if quick and not _CHECK:
            return None
        found, exhausted = self._bfs_work(yield_work, avoid_robots, self.SEARCH_LIMIT)
        if found is None and not exhausted:
            if refused is not None and (self._bfs_depth + 1) * refused[0] > refused[1] and \
                    self.p.yield_by == "manhattan" and self._candidates("planned", yield_work).size:
                if not _CHECK:
                    return None
                far = self.nearest_work(yield_work, avoid_robots=avoid_robots)
                if far is not None and not len(far[0]) * refused[0] > refused[1]:
                    raise AssertionError(f"far search skipped, yet it finds a way of {len(far[0])}")
                return None
            found, certain = self._far_work(yield_work, avoid_robots,
                                            refused if self.p.yield_by == "manhattan" else None)
            if refused is not None and found is None and certain and _CHECK:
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
        south, last = rows * cols - cols, cols - 1  # i < south: not on the last row
        prev = {s: -1}
        q = deque([s])
        popleft = q.popleft
        frontier_goal = None
        budget = limit if limit is not None else -1
        i = s
        while q:
            if budget == 0:
                if frontier_goal is not None:
                    break
                # every cell nearer than the last one taken was taken: all work of its own is farther
                self._bfs_depth = len(self._unwind(prev, i))
                return None, False
            budget -= 1
            i = popleft()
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
                    if j not in occupied and not (rivals and _someone_nearer(divmod(j, cols), start, rivals, me, slack)) \
                            and not (other is not None and other[j]) \
                            and not (goals and _near_any(divmod(j, cols), goals, reserve)):
                        return (self._unwind(prev, j), "planned"), True
                    q.append(j)
                elif v == UNKNOWN:
                    # a frontier: unknown next to a covered cell (not next to someone's plan), and
                    # not nearer to another robot at work
                    if (frontier_goal is None and j not in occupied and st[i] == COVERED
                            and not (rivals and _someone_nearer(divmod(j, cols), start, rivals, me, slack))
                            and not (other is not None and other[j])):
                        frontier_goal = j
                    elif j != frontier_goal:
                        del prev[j]  # may still be reached from a covered cell
                else:
                    q.append(j)
        if frontier_goal is not None:
            return (self._unwind(prev, frontier_goal), "frontier"), True
        return None, True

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
                path = self._astar(int(cand[attempt]), goals, avoid_robots, kind == "frontier",
                                   refused if attempt == 0 and kind == "planned" else None)
                if path is False:
                    if self._reachable(goals, avoid_robots):
                        return None, True
                    path = self._astar(int(cand[attempt]), goals, avoid_robots, kind == "frontier")
                if path:
                    return (path, kind), True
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
               refused: tuple[int, float] | None = None) -> list[Cell] | None | bool:
        """A* over known free cells from the robot to ``goal`` (stopping early at any of ``goals``).
        ``refused=(k, limit)``: False (given up) once every way to a goal still to be found has n
        cells with n * k > limit (A* pops f = g + h in order, h consistent: a goal x not popped yet
        has g(x) >= f - h(x), h(x) its Manhattan distance to ``goal``).

        Entries (f, g, cell) are unique, so the heap pops them in one order whatever the order of
        the pushes: the four neighbours are written out, the cells that may be entered are one byte
        string (known free, or an UNKNOWN goal; not blocked) and g is a list."""
        cols, rows = self.cols, self.rows
        s = self.p.cell[0] * cols + self.p.cell[1]
        gr, gc = divmod(goal, cols)
        block = self._blocked(avoid_robots)
        edges = self.p.edges_from()  # i -> the cells j with a wall felt between i and j
        st = self.merged()
        n = rows * cols
        free = st.translate(_FREE)  # 1: COVERED or PLANNED
        if block or unknown_goal:
            free = bytearray(free)
            if unknown_goal:
                for j in goals:
                    if st[j] == UNKNOWN:
                        free[j] = 1
            for j in block:
                if 0 <= j < n:
                    free[j] = 0
        south, last = n - cols, cols - 1  # i < south: not on the last row
        # a heap entry (f, g, i) as one int ((f * B + g) * B + i): the same order, cheaper to compare
        bits = n.bit_length() + 1
        mask = (1 << bits) - 1
        prev = {s: -1}
        g = [1 << 60] * n
        g[s] = 0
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
                return False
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
        block = self._blocked(False)
        quick = self._work_reached(s, block)
        if quick is not None and not _CHECK:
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


# known free states (COVERED, PLANNED) -> 1, the others -> 0 (bytes.translate)
_FREE = bytes(1 if v in (COVERED, PLANNED) else 0 for v in range(256))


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


def _near_any(cell: Cell, goals: list[Cell], radius: int) -> bool:
    r, c = cell
    return any(abs(g[0] - r) + abs(g[1] - c) <= radius for g in goals)


def _dir(a: Cell, b: Cell) -> int:
    dr, dc = b[0] - a[0], b[1] - a[1]
    return STEPS.index((dr, dc))

