"""Rerun logging of the world process (``misc-world run``): its ``on_tick`` hook.

:class:`WorldRerun` builds a :class:`WorldView` in a background thread (Rerun's import, about 0.6 s of
CPU, overlaps the agents joining); the view logs what ``misc_mapstore.viz.stream`` documents for the
world: the plan and the blueprint at the start, then at most 5 frames/s and a forced final frame.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from typing import Any

from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.messages import Status
from misc_world.core.world import TICK_SECONDS
from misc_world.floorplan.plan import FloorPlan

log = logging.getLogger("misc.world")

WorldNode = Any  # misc_world.node.node.WorldNode: read only (its core), never imported here


class WorldView:
    """Rerun logging of the world (``misc_mapstore.viz.stream``, entity paths there): the plan and the
    blueprint at the start; then, at most 5 frames/s (a Throttle; ``on_tick`` costs a clock read
    otherwise) and once more, forced, at the end: the shared map through a realtime MapClient replica
    (no writer; synced with the store before the final frame), each robot's disc, heading, phase label,
    target cell and trajectory (every cell of its path, as corners: a throttled frame cuts no corner),
    the run's events (the recorder's, planner events included) and the scalars (coverage, repetition,
    moves per robot).  The agents log their own GATE cells, route goal and phase changes."""

    def __init__(self, viz, session, keys: Keys, plan: FloorPlan) -> None:
        from misc_mapstore.replica import MapClient
        from misc_mapstore.viz.options import Throttle
        from misc_world.viz import run as viz_run  # noqa: F401 - imported here (setup thread), used per frame

        self.viz = viz
        self.plan = plan
        self.throttle = Throttle(min_interval_s=0.2)
        self.map = MapClient(session, keys, plan.rows, plan.cols, writer=None, ordered=False)
        self.events_seen = 0
        self._last: dict[str, tuple] = {}
        self._cells: dict = {}  # robot -> its path so far as an (n, 2) array
        viz.log_floorplan(plan)
        viz.send_blueprint()
        # the map as the run starts (all unknown): the first map frame's set-up cost (the annotation
        # context, tens of ms) is paid here, in the setup thread, not in the clock's first tick
        viz.log_map(self.map.grid.array, plan.cell_size, 0, 0.0)

    def __call__(self, node: WorldNode, force: bool = False) -> None:
        core = node.core
        t = core.tick
        if not self.throttle.should_log(t, force=force):
            return
        try:
            self._frame(node, t, force)
        except Exception as e:  # noqa: BLE001 - logging never stops the world
            log.warning("rerun frame failed: %s: %s", type(e).__name__, e)

    def _frame(self, node: WorldNode, t: int, final: bool) -> None:
        from misc_world.viz.run import event_text

        core = node.core
        viz, plan, st = self.viz, self.plan, t * TICK_SECONDS
        if final:
            with contextlib.suppress(Exception):
                self.map.sync(timeout=2.0)  # the store's final map, whatever deltas were in flight
        viz.log_map(self.map.grid.array, plan.cell_size, t, st)
        pose = getattr(core.engine, "pose", None)
        rec = core.recorder
        radius = float(getattr(core.engine, "radius", None) or plan.cell_size * 0.45)
        for rid, slot in core.slots.items():
            body = core.engine.state(rid)
            if pose is not None:
                x, y, _ = pose(rid)
            else:
                x, y = plan.centre(body.cell)
            ann = slot.announce
            running = slot.status == Status.RUNNING.value
            phase = ann.phase if running and ann is not None else slot.status
            target = ann.target if running and ann is not None else None
            path = rec.robots[rid].path if rid in rec.robots else []
            key = (float(x), float(y), body.heading, phase, target, len(path))
            if self._last.get(rid) == key:
                continue
            self._last[rid] = key
            viz.log_robot(rid, x, y, body.heading, radius, phase=phase, target_cell=target,
                          tick=t, sim_time=st, cell_size=plan.cell_size)
            self._trajectory(rid, path, (float(x), float(y)), radius)
        for e in rec.events[self.events_seen:]:
            level = "WARN" if e.get("event") in ("kill", "failure", "lost", "deadline", "silent") else "INFO"
            viz.log_event(event_text(e), tick=e.get("tick", t), level=level,
                          sim_time=e.get("tick", t) * TICK_SECONDS)
        self.events_seen = len(rec.events)
        viz.log_scalars(t, sim_time=st, coverage=rec.coverage_fraction(), repetition=rec.repetition_rate(),
                        moves={r: x.moves for r, x in rec.robots.items()})

    def _trajectory(self, rid: str, path: list, here: tuple[float, float], radius: float) -> None:
        """The robot's whole path (cell centres, as corners) and where it is now, over the sampled strip."""
        import rerun as rr

        from misc_mapstore.viz.palette import robot_colour
        from misc_world.viz.run import trajectory_points

        rec = self.viz.recording
        if rec is None or not path:
            return
        pts = trajectory_points(self._cells, rid, path, float(self.plan.cell_size), here)
        rec.log(f"world/robots/{rr.escape_entity_path_part(rid)}/trajectory",
                rr.LineStrips2D([pts], colors=[robot_colour(rid)], radii=[max(radius * 0.08, 0.3)],
                                draw_order=10.0))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.map.close()
        self.viz.close()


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
