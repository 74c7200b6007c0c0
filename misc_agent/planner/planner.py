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
  ends, if still OBSTACLE: ``deferred``; so is an OBSTACLE neighbour not taken back because another
  robot is in it or driving into it, which may bump).  A robot's searches for work left ignore the cells
  it avoids for a while (a robot waiting in its way): it waits rather than ends.  Moves made to reach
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
  ``policy="paper"``, whose decisions stay those before it.  ``trip_eta_by="path"`` (the default since
  session 13; ``"manhattan"`` is the rule before it): when that estimate says no, a robot at work's
  arrival is the longer of its Manhattan distance plus its backlog and its shortest way there round
  the walls known (over every cell not known blocked, UNKNOWN ones too: never longer than its real
  way), ``_eta_path``; behind walls and in mazes the way is far longer than the Manhattan distance.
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
  bumping into it or passing the other cell.  A body's cell, once known, is written COVERED (its
  centre reached it, even when the robot failed before it could say so).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

import misc_agent.planner.switches as switches
from misc_agent.planner.context import _Ctx, _open_beside
from misc_agent.planner.decision import Decision
from misc_agent.planner.fast import FastPath
from misc_agent.planner.neighbourhood import (
    _BOUNDARY,
    _DETOUR,
    _DIRS,
    _FORWARD,
    _LEFT,
    _ONLINE,
    _ORDER,
    _ORDER_STEPS,
    _PINCH,
    _PLAN_STEPS,
    _PLAN_STEPS_LEFT,
    _RIGHT,
    _RING_BIT,
    _SIDE_OFFSET,
    _STOP,
    _U0,
    _U1,
    _U2,
    _U3,
    _U4,
    _U5,
    _U6,
    _U7,
    _border_ring_mask,
    _flat_steps,
)
from misc_agent.planner.others import Others
from misc_agent.planner.team import TeamRules
from misc_mapstore.protocol.cells import STEPS, Cell, robot_order, step
from misc_mapstore.protocol.lattice import COVERED, OBSTACLE, PLANNED, UNKNOWN, Grid
from misc_mapstore.protocol.messages import MAX_SUSPECTS, Action, Announce, Observation

POLICIES = ("rejoin", "paper")


class Planner(FastPath, TeamRules):
    """One robot's MISC planner: the rules below; its fast path (``fast.py``) and its dead ends and team
    rules (``team.py``) are its other parts."""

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
        trip_eta_by: str = "path",
    ) -> None:
        if policy not in POLICIES:
            raise ValueError(f"unknown policy {policy!r} (one of {', '.join(POLICIES)})")
        if trip_price not in ("sight", "count"):
            raise ValueError(f"unknown trip_price {trip_price!r} (sight or count)")
        if yield_by not in ("manhattan", "path"):
            raise ValueError(f"unknown yield_by {yield_by!r} (manhattan or path)")
        if trip_eta_by not in ("manhattan", "path"):
            raise ValueError(f"unknown trip_eta_by {trip_eta_by!r} (manhattan or path)")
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
        self.trip_eta_by = trip_eta_by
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
        self._adopted: set[str] = set()  # failed robots whose announced suspects were taken over
        self.avoid: dict[Cell, int] = {}  # cells a robot held too long -> tick until which to avoid
        self.intent: Cell | None = None  # the cell a turn was for
        self.waited = 0  # consecutive ticks the wanted cell was held by another robot
        self.ended = False
        self.tick = 0
        self._idle_until = 0
        self._idle_backoff = 1
        self._free_memo = None  # ``free_work``'s last search for the nearest work cell (``team._FreeMemo``)
        self._bfs_memo: dict = {}  # the last bounded ``_bfs_work`` search by arguments (``search._BfsMemo``)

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
        if self.suspects or self.deferred:
            # said so that a survivor tries them should this robot fail first (``_adopt_suspects``)
            sus = tuple(dict.fromkeys(self.suspects + self.deferred))[:MAX_SUSPECTS]
            return Announce(self.robot, self.start, self.cell, decision.target, self.heading, decision.phase,
                            decision.action == _FORWARD, goal, sus)
        return Announce(self.robot, self.start, self.cell, decision.target, self.heading, decision.phase,
                        decision.action == _FORWARD, goal)

    def _adopt_suspects(self, others: Mapping[str, Announce], failed) -> None:
        """The suspects a failed robot announced last become this robot's, put aside (``deferred``: tried
        before it ends, unless the cell is settled by then): only that robot knew them, and a cell it
        marked OBSTACLE by a bump that proved only the move blocked may be free (before, a robot killed
        with such a cell untried left it uncovered, the run one cell short)."""
        for rid in failed:
            if rid in self._adopted:
                continue
            self._adopted.add(rid)
            a = others.get(rid)
            if a is not None:
                for s in a.suspects:
                    self._defer(s)

    def _defer(self, s: tuple[Cell, Cell]) -> None:
        """Put suspect ``s`` (cell, side) aside, once: tried before this robot ends, if still OBSTACLE then."""
        if s not in self.deferred and s not in self.suspects:
            self.deferred.append(s)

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
        if failed and not self._adopted.issuperset(failed):
            self._adopt_suspects(others, failed)
        if switches.FAST:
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
        for body in ctx.permanent:
            # a failed or ended robot's body, where it is known to stand: its centre reached that cell,
            # so the cell is covered, even when the robot failed before it could say so (killed on
            # arriving, its cell would stay PLANNED on the shared map for good)
            ctx.write(body, COVERED)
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
        ``_reopened`` takes back (or None): one pass, each cell's state read once.  Any further one it
        would take back becomes a suspect with this cell as its side (tried from here before the robot
        ends): the robot enters one cell a tick, and before, the others were forgotten."""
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
            elif v == OBSTACLE:
                n = self._reopened_at(ctx, (r, c), j)
                if n is None:
                    continue
                if reopened is None:
                    reopened = n
                elif (n, self.cell) not in self.suspects:
                    # a second neighbour to take back: this tick enters the first, and nobody else
                    # would come for this one (QA: a plan where a robot took one of two and the other
                    # stayed OBSTACLE, the run one cell short): a suspect, tried from here before it ends
                    self.suspects.append((n, self.cell))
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
                and (self.cell[0] * self.cols + self.cell[1], j) not in self.blocked_edges):
            if not ctx.is_robot(n) and not ctx.is_maybe(n):
                return n
            # another robot is in it or driving into it: should that one bump, the mark stays and nobody
            # comes back to this side (QA: a cell entered from one side only, the run one cell short), so
            # it is tried from here before this robot ends, if still OBSTACLE then (``deferred``)
            self._defer((n, self.cell))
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
