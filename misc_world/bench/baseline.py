"""The baseline a user of bump-only robots has today: random-bounce robots (no map, no sharing).

Each robot drives forward; on every bump (a forward move aborted, or the front bumper pressed at
rest) it turns to a random other heading, one 90-degree turn per tick (two for a reversal), then
drives on.  Robots know nothing of each other or of the map.  ``bounce_run`` runs them on the exact
grid engine (``GridWorld``, the same move rules as MISC runs) and records the moves (summed over
robots, successful forward moves, as the ``misc-report/1`` counts them) at which coverage first
reaches each threshold.  Pure and seeded: the same plan, starts and seed give the same result.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from misc_mapstore.protocol.cells import STEPS, Cell
from misc_mapstore.protocol.messages import Action
from misc_world.core.metrics import coverable_mask
from misc_world.engines.engine import BodyState
from misc_world.engines.grid import GridWorld
from misc_world.floorplan.plan import FloorPlan

THRESHOLDS: tuple[float, ...] = (0.9, 0.99, 1.0)
DEFAULT_CAP_FACTOR = 200  # moves cap = this x the coverable cells
MODES: tuple[str, ...] = ("angle", "axis")


@dataclass
class _Line:
    """The straight line a robot follows since its last bump: origin cell and unit direction (dr, dc)."""

    origin: Cell
    dr: float
    dc: float


@dataclass
class BounceController:
    """Random-bounce decisions for a set of robots (pure apart from its seeded RNG).

    ``mode="angle"`` (default): after a bump the robot turns to a random direction pointing away
    from what it bumped (uniform in the half-plane behind the bumped side, as a bump-only vacuum
    robot does) and drives the straight line of that direction, as the grid allows it: each move is
    the 4-neighbour that keeps it nearest the line (a digital line; changing between the two axes
    of the line costs turns, not moves).  ``mode="axis"``: the literal grid version, a new random
    heading among the three others, straight on until the next bump (in an open room one robot then
    only ever runs along its start row and column and the walls: shown for completeness).
    """

    rng: random.Random
    mode: str = "angle"
    lines: dict[str, _Line] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown bounce mode {self.mode!r} (use {', '.join(MODES)})")

    def decide(self, states: Mapping[str, BodyState]) -> dict[str, Action]:
        """One action per robot from its last body state (iterated in sorted order)."""
        out: dict[str, Action] = {}
        for robot in sorted(states):
            st = states[robot]
            line = self.lines.get(robot)
            if line is None:  # the first tick: drive straight ahead
                dr, dc = STEPS[st.heading]
                line = self.lines[robot] = _Line(st.cell, float(dr), float(dc))
            want = self._heading(line, st.cell)
            if want == st.heading and (st.bumped or "front" in st.contacts):
                line = self.lines[robot] = self._bounce(st.cell, st.heading)
                want = self._heading(line, st.cell)
            out[robot] = _turn_towards(st.heading, want)
        return out

    def _bounce(self, cell: Cell, bumped_heading: int) -> _Line:
        if self.mode == "axis":
            h = self.rng.choice([h for h in range(4) if h != bumped_heading])
            dr, dc = STEPS[h]
            return _Line(cell, float(dr), float(dc))
        br, bc = STEPS[bumped_heading]
        base = math.atan2(br, bc)  # angle of the bumped direction in (col, row) axes
        a = base + math.pi / 2 + self.rng.random() * math.pi  # the half-plane away from it
        dr, dc = math.sin(a), math.cos(a)
        # never exactly along the bumped side's wall (that would slide and bump for ever)
        if abs(dr * br + dc * bc) < 1e-6:
            dr, dc = dr - 1e-3 * br, dc - 1e-3 * bc
        return _Line(cell, dr, dc)

    @staticmethod
    def _heading(line: _Line, cell: Cell) -> int:
        """The heading of the next cell of the digital line from ``cell``."""
        best_h, best = 0, (math.inf, 0.0)
        for h, (sr, sc) in enumerate(STEPS):
            along = sr * line.dr + sc * line.dc
            if along <= 1e-9:
                continue
            pr, pc = cell[0] + sr - line.origin[0], cell[1] + sc - line.origin[1]
            key = (round(abs(pr * line.dc - pc * line.dr), 9), -along)  # offset of the next centre
            if key < best:
                best_h, best = h, key
        return best_h


def _turn_towards(heading: int, want: int) -> Action:
    delta = (want - heading) % 4
    if delta == 0:
        return Action.FORWARD
    if delta == 3:
        return Action.LEFT
    return Action.RIGHT  # a quarter turn right, or the first of two for a reversal


@dataclass(frozen=True)
class BounceResult:
    robots: int
    seed: int
    coverable: int
    cap_moves: int
    moves_to: dict[float, int | None]  # threshold -> summed moves when first reached (None: not within cap)
    total_moves: int
    ticks: int
    covered: int
    bumps: int
    tick_capped: bool  # the tick bound ended the run before the move cap

    @property
    def complete(self) -> bool:
        return self.covered >= self.coverable


def _start_heading(plan: FloorPlan, cell: Cell) -> int:
    from misc_world.floorplan.starts import start_heading

    return start_heading(plan, cell)


def bounce_run(plan: FloorPlan, starts: Mapping[str, Cell], *, seed: int = 0,
               thresholds: Iterable[float] = THRESHOLDS, cap_factor: float = DEFAULT_CAP_FACTOR,
               cap_moves: int | None = None, max_ticks: int | None = None,
               headings: Mapping[str, int] | None = None, mode: str = "angle") -> BounceResult:
    """Run random-bounce robots from ``starts`` until every coverable cell is covered, the summed
    moves reach ``cap_moves`` (default ``cap_factor`` x the coverable cells) or ``max_ticks`` ticks
    pass (default ``4 * cap_moves / k + 1000``).  Robots start facing as MISC robots do
    (``starts.start_heading``) unless ``headings`` says otherwise; ``mode`` as in ``BounceController``."""
    rng = random.Random(seed)
    if mode not in MODES:
        raise ValueError(f"unknown bounce mode {mode!r} (use {', '.join(MODES)})")
    world = GridWorld(plan)
    names = sorted(starts)
    k = max(1, len(names))
    mask = coverable_mask(plan, [tuple(starts[r]) for r in names])
    n = int(mask.sum())
    covered = mask.copy()
    covered[:] = False
    count = 0
    states: dict[str, BodyState] = {}
    for r in names:
        cell = tuple(starts[r])
        h = headings[r] if headings is not None and r in headings else _start_heading(plan, cell)
        states[r] = world.add_robot(r, cell, h)
        if mask[cell] and not covered[cell]:
            covered[cell] = True
            count += 1
    cap = int(cap_moves) if cap_moves is not None else int(math.ceil(cap_factor * n))
    tick_bound = int(max_ticks) if max_ticks is not None else 4 * cap // k + 1000
    ths: Sequence[float] = sorted(set(float(t) for t in thresholds))
    need = [min(n, int(math.ceil(t * n - 1e-9))) for t in ths]
    moves_to: dict[float, int | None] = {t: None for t in ths}
    moves = bumps = tick = 0
    nxt = 0  # index of the next threshold to reach

    def note() -> int:
        i = nxt
        while i < len(ths) and count >= need[i]:
            moves_to[ths[i]] = moves
            i += 1
        return i

    nxt = note()
    ctl = BounceController(rng, mode)
    while count < n and moves < cap and tick < tick_bound:
        actions = ctl.decide(states)
        states = world.step(actions)
        tick += 1
        for st in states.values():
            if st.moved:
                moves += 1
                c = st.cell
                if mask[c] and not covered[c]:
                    covered[c] = True
                    count += 1
            elif st.bumped:
                bumps += 1
        if nxt < len(ths) and count >= need[nxt]:
            nxt = note()
    return BounceResult(robots=len(names), seed=seed, coverable=n, cap_moves=cap, moves_to=moves_to,
                        total_moves=moves, ticks=tick, covered=count, bumps=bumps,
                        tick_capped=tick >= tick_bound and count < n and moves < cap)


__all__ = ["THRESHOLDS", "DEFAULT_CAP_FACTOR", "MODES", "BounceController", "BounceResult", "bounce_run"]
