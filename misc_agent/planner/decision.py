"""What the planner returns for one tick: ``Decision``, the action, the map writes it implies, its
target and phase, whether it is a fallback move, and the events."""

from __future__ import annotations

from dataclasses import dataclass

from misc_mapstore.protocol.cells import Cell
from misc_mapstore.protocol.frozen import fast_init
from misc_mapstore.protocol.lattice import CellWrite
from misc_mapstore.protocol.messages import Action


@fast_init
@dataclass(frozen=True, slots=True)
class Decision:
    action: Action
    writes: tuple[CellWrite, ...]
    target: Cell | None
    phase: str
    fallback: bool = False
    events: tuple[str, ...] = ()
