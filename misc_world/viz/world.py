"""Rerun logging of the world process (``misc-world run``): its ``on_tick`` hook.

:class:`WorldRerun` builds a :class:`WorldView` in a background thread (Rerun's import, about 0.6 s of
CPU, overlaps the agents joining); the view logs what ``misc_mapstore.viz.stream`` documents for the
world: the plan and the blueprint at the start, then at most 5 frames/s and a forced final frame, through
the in-process run's logger.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from types import SimpleNamespace
from typing import Any

from misc_mapstore.protocol.keys import Keys
from misc_world.floorplan.plan import FloorPlan

log = logging.getLogger("misc.world")

WorldNode = Any  # misc_world.node.node.WorldNode: read only (its core), never imported here


class WorldView:
    """Rerun logging of the world process: the same frames as an in-process run
    (:class:`misc_world.viz.run.RunLogger`: the plan and the blueprint at the start, then at most 5
    frames/s and a forced final one with the shared map, each robot's disc, heading, phase, target and
    trajectory, the run's events and the scalars), the shared map read through a realtime MapClient
    replica (no writer; synced with the store before the final frame).  The agents log their own GATE
    cells, route goal and phase changes."""

    def __init__(self, viz, session, keys: Keys, plan: FloorPlan) -> None:
        from misc_mapstore.replica import MapClient
        from misc_world.viz.run import RunLogger

        self.map = MapClient(session, keys, plan.rows, plan.cols, writer=None, ordered=False)
        self.logger = RunLogger(viz, plan, prime=False)
        # the map as the run starts (all unknown): the first map frame's set-up cost (the annotation
        # context, tens of ms) is paid here, in the setup thread, not in the clock's first tick
        viz.log_map(self.map.grid.array, plan.cell_size, 0, 0.0)

    def __call__(self, node: WorldNode, force: bool = False) -> None:
        if not force:
            self.logger(node.core.tick, node.core, self.map.grid, {})
            return
        with contextlib.suppress(Exception):
            self.map.sync(timeout=2.0)  # the store's final map, whatever deltas were in flight
        self.logger.finish(SimpleNamespace(grid=self.map.grid, report=node.report))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.map.close()
        self.logger.close()


class WorldRerun:
    """The world's ``on_tick`` for Rerun: a :class:`WorldView` built in a background thread, so that
    Rerun's import (about 0.6 s of CPU) overlaps the agents starting and joining (their spawn requests
    are answered meanwhile); the first tick waits for what is left of it (bounded), so none of it runs
    beside the clock after that.  Process ``world``, recording id ``--recording-id`` or the run id."""

    def __init__(self, args, session, keys: Keys, plan: FloorPlan, run: str) -> None:
        self.view: WorldView | None = None
        self._waited = False
        self._thread = threading.Thread(target=self._build, args=(args, session, keys, plan, run),
                                        name="rerun-setup", daemon=True)
        self._thread.start()

    def _build(self, args, session, keys: Keys, plan: FloorPlan, run: str) -> None:
        try:
            from misc_mapstore.viz.stream import Viz

            viz = Viz.from_args(args, recording_id=getattr(args, "recording_id", None) or run, process="world")
            if viz.enabled:
                self.view = WorldView(viz, session, keys, plan)
        except Exception as e:  # noqa: BLE001 - no viewer, the run goes on
            log.warning("Rerun logging disabled: %s: %s", type(e).__name__, e)

    def ready(self, timeout: float = 15.0) -> None:
        """Wait for the setup (bounded)."""
        if not self._waited:
            self._waited = True
            self._thread.join(timeout)

    def __call__(self, node: WorldNode, force: bool = False) -> None:
        self.ready()
        if self.view is not None:
            self.view(node, force=force)

    def close(self) -> None:
        self._thread.join(15.0)
        if self.view is not None:
            self.view.close()
