"""The MISC planner: a pure, deterministic state machine (no I/O).

``Planner.step(observation, grid, others, failed) -> Decision``: one action and the map writes it
implies.  The same object runs inside the in-process grid engine and inside the misc-agent process.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from misc_mapstore.lattice import Cell, CellWrite, Grid
from misc_mapstore.messages import Action, Announce, Observation


@dataclass(frozen=True, slots=True)
class Decision:
    action: Action
    writes: tuple[CellWrite, ...]
    target: Cell | None
    phase: str
    fallback: bool = False
    events: tuple[str, ...] = ()


class Planner:
    """One robot's MISC planner (implementation in progress)."""

    def __init__(self, robot: str, rows: int, cols: int, *, start: Cell, policy: str = "rejoin") -> None:
        self.robot = robot
        self.rows = rows
        self.cols = cols
        self.start = start
        self.policy = policy

    def step(
        self,
        obs: Observation,
        grid: Grid,
        others: Mapping[str, Announce],
        failed: frozenset[str] = frozenset(),
    ) -> Decision:
        raise NotImplementedError

    @property
    def gates(self) -> tuple[Cell, ...]:
        return ()
