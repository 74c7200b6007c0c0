"""Rerun logging of a run's world frames: the ``on_tick`` hook of :func:`misc_world.launch.inprocess.run`,
and of the world process through :class:`misc_world.viz.world.WorldView`.

A :class:`RunLogger` turns the engine's per-tick callback into :class:`misc_mapstore.viz.stream.Viz` calls
(entity paths and timelines as documented there):

- at the start (construction): the true floor plan and the blueprint;
- when robots join (at the start, at an add): each robot's start cell, where it really started;
- every tick, cheaply (a few microseconds, nothing logged yet): the recorder's new events (join,
  hand-over, gate-set / gate-closed, kill, add, done, stopped, ...; a robot failed for good clears its
  GATE cells), one row of scalars (coverage
  fraction = covered / coverable, repetition rate, moves per robot) and each robot's GATE cells when
  they changed, kept in memory;
- at a frame, chosen by a :class:`~misc_mapstore.viz.stream.Throttle` (default: at most every 0.2 s of
  wall time, the first one 0.2 s after the start) and once more, forced, at the end
  (:meth:`RunLogger.finish`): the shared map, each robot (disc of its true size, heading, trajectory
  through every cell it drove, phase, target cell), and what was gathered since the last frame, sent
  as columns (``send_columns``) at their own ticks: the events, the GATE overlays and the scalars keep
  one row per tick (or per change) at the cost of one call per entity and frame.

Everything is on the ``tick`` and ``sim_time`` (= tick * ``TICK_SECONDS``) timelines.  Nothing is
printed, and a logging failure never reaches the planners (warned once, then silent)::

    viz = Viz.from_args(args, recording_id=run_id, process="grid")
    with RunLogger(viz, plan) as logger:
        res = run(cfg, on_tick=logger)
        logger.finish(res)
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from misc_mapstore.protocol.messages import Status
from misc_mapstore.viz.options import Throttle
from misc_mapstore.viz.palette import robot_colour
from misc_mapstore.viz.stream import Viz
from misc_world.core.world import TICK_SECONDS

log = logging.getLogger(__name__)

DIAMETER_FRAC = 0.9  # a robot's disc in cells when the engine does not say (the physics default)
_Z_TRAJ = 10.0  # draw order of trajectories, as misc_mapstore.viz.stream draws them
_WARN_EVENTS = frozenset({"kill", "failure", "lost", "deadline", "silent", "add-refused", "add-never-joined"})
_FAIL_EVENTS = frozenset({"kill", "failure", "lost", "deadline", "silent"})  # the recorder's fail_robot reasons


def has_viewer_options(args: argparse.Namespace) -> bool:
    """Whether any Rerun option (--viewer, --connect-viewer, --serve-viewer, --rrd) was given."""
    return bool(getattr(args, "viewer", False) or getattr(args, "connect_viewer", None)
                or getattr(args, "serve_viewer", None) is not None or getattr(args, "rrd", None))


def default_recording_id(map_name: str) -> str:
    """``misc-grid-<map>``: the map's file stem (or built-in name), safe for a recording id."""
    stem = Path(str(map_name)).stem or "map"
    return "misc-grid-" + re.sub(r"[^A-Za-z0-9_.-]+", "-", stem)


def event_text(e: dict) -> str:
    """One recorder event as a log line: ``kill robot 2``, ``gate-set robot 1 cell=[3, 4]``."""
    parts = [str(e.get("event", "?"))]
    if "robot" in e:
        parts.append(f"robot {e['robot']}")
    parts += [f"{k}={v}" for k, v in e.items() if k not in ("tick", "event", "robot")]
    return " ".join(parts)


class RunLogger:
    """Consumes ``run(cfg, on_tick=logger)`` and logs the run through ``viz`` (see the module doc).

    ``throttle`` decides when a frame is sent (``prime``: not on the first tick but one interval
    after the start, so a short run costs one frame); ``radius`` is the robots' disc radius in world
    units (default: the engine's ``radius``, else 0.45 cell, the physics robot's 0.9 cell diameter).
    The logger keeps references to the run's core, grid and planners between ticks (read only).
    """

    def __init__(self, viz: Viz, plan: Any, *, throttle: Throttle | None = None,
                 radius: float | None = None, prime: bool = True) -> None:
        self.viz = viz
        self.plan = plan
        self.throttle = throttle if throttle is not None else Throttle(min_interval_s=0.2)
        self.cell_size = float(plan.cell_size)
        self.radius = radius
        self.frames = 0
        self._core: Any = None
        self._grid: Any = None
        self._planners: dict[str, Any] = {}
        self._events_seen = 0
        self._joined = False
        self._finished = False
        self._warned = False
        self._gates: dict[str, list] = {}  # each robot's GATE cells as last seen
        self._g_buf: dict[str, list[tuple[int, tuple]]] = {}  # GATE changes not sent yet: (tick, cells)
        self._robot_last: dict[str, tuple] = {}
        self._cells: dict[str, np.ndarray] = {}  # each robot's path as an array, converted once
        # scalar rows not sent yet: (tick, covered, coverable, moves per robot in joining order)
        self._rows: list[tuple[int, int, int, list[int], int]] = []
        self._robot_ids: Any = {}
        self._e_buf: list[tuple[int, str, str]] = []  # events not sent yet: (tick, text, level)
        self._starts: dict[str, tuple[int, int]] = {}  # each robot's start cell, as logged
        if viz.enabled:
            viz.log_floorplan(plan, starts=False)  # the run's own starts: _starts, as robots join
            viz.send_blueprint()
            if prime:
                self.throttle.should_log(0)  # the first frame one interval after the start

    # ---- the hook

    def __call__(self, tick: int, core: Any, grid: Any, planners: dict[str, Any]) -> None:
        """``on_tick(tick, core, grid, planners)``: called by the engine after every tick."""
        if not self.viz.enabled:
            return
        self._core, self._grid, self._planners = core, grid, planners
        try:
            self._events(core)
            self._sample(tick, core)
            self._gate_changes(tick, planners)
            if self.throttle.should_log(tick):
                self._frame(tick)
        except Exception as exc:  # noqa: BLE001 - logging must never break a run
            self._warn(exc)

    on_tick = __call__

    def finish(self, result: Any = None) -> None:
        """The forced final frame: the final map (``result.grid`` when given), robots, GATE cells,
        the last scalars and a summary line.  Idempotent."""
        if self._finished or not self.viz.enabled:
            return
        self._finished = True
        try:
            if result is not None and getattr(result, "grid", None) is not None:
                self._grid = result.grid
            core = self._core
            if core is not None:
                self._events(core)
                self._sample(core.tick, core, replace=True)
                self._gate_changes(core.tick, self._planners)
                self._frame(core.tick)
                tick = core.tick
            else:  # the run never ticked (no robot): the map and the report's numbers
                tick = int((getattr(result, "report", None) or {}).get("ticks", 0))
                if self._grid is not None:
                    self.viz.log_map(self._grid.array, self.cell_size, tick, tick * TICK_SECONDS)
                self._scalars_from_report(tick, getattr(result, "report", None))
            report = getattr(result, "report", None)
            if report:
                self._e_buf.append((tick,
                    f"end: covered {report['covered_cells']}/{report['coverable_cells']}, "
                    f"complete {'yes' if report['complete'] else 'no'}, total moves {report['total_moves']}, "
                    f"repetition {100.0 * report['repetition_rate']:.2f}%, makespan {report['makespan_ticks']}",
                    "INFO"))
            self._send_events()
        except Exception as exc:  # noqa: BLE001
            self._warn(exc)

    def close(self) -> None:
        """Finish (if not yet) and close the Viz (flush the .rrd, stop a server it started)."""
        self.finish()
        self.viz.close()

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- parts

    def _warn(self, exc: Exception) -> None:
        if not self._warned:
            self._warned = True
            log.warning("rerun logging of the run failed (%s: %s); further failures are silent",
                        type(exc).__name__, exc)

    def _radius(self, core: Any) -> float:
        if self.radius is None:
            r = getattr(core.engine, "radius", None)
            self.radius = float(r) if r else DIAMETER_FRAC * self.cell_size / 2.0
        return self.radius

    def _events(self, core: Any) -> None:
        """Queue the recorder's new events (sent with the next frame, at their own ticks)."""
        rec, buf = core.recorder, self._e_buf
        if not self._joined:
            self._joined = True
            added = {e.get("robot") for e in rec.events if e.get("event") == "add"}
            for rid, r in rec.robots.items():
                if rid not in added and r.joined_tick == 0:
                    buf.append((0, f"join robot {rid} cell={list(r.start)}", "INFO"))
        if len(rec.robots) != len(self._starts):
            self._log_starts(rec)
        events = rec.events
        if len(events) > self._events_seen:
            held = getattr(core, "held", ())
            for e in events[self._events_seen:]:
                name = e.get("event")
                level = "WARN" if name in _WARN_EVENTS else "INFO"
                tick = int(e.get("tick", core.tick))
                buf.append((tick, event_text(e), level))
                rid = e.get("robot")
                if name in _FAIL_EVENTS and rid is not None and rid not in held:
                    # a failed robot's GATE cells died with it: clear its overlay (logged by its agent, or
                    # by _gate_changes), else it stayed on the map to the end; a robot held for a rejoin
                    # (--rejoin-grace) keeps it
                    self._g_buf.setdefault(str(rid), []).append((tick, []))
            self._events_seen = len(events)

    def _log_starts(self, rec: Any) -> None:
        """Where the robots really started (``--start``, map marks, free cells; an added robot from its
        add's tick), not the plan's marks: logged when a robot joins (a few times a run)."""
        new = {rid: tuple(r.start) for rid, r in rec.robots.items() if rid not in self._starts}
        if not new:
            return
        self._starts.update(new)
        tick = max(int(rec.robots[rid].joined_tick) for rid in new)
        self.viz.log_starts(self._starts, self.cell_size, tick, tick * TICK_SECONDS)

    def _send_events(self) -> None:
        rec, buf = self.viz.recording, self._e_buf
        if rec is None or not buf:
            return
        self._e_buf = []
        t = np.asarray([b[0] for b in buf], dtype=np.int64)
        rec.send_columns("events", indexes=[rr.TimeColumn("tick", sequence=t),
                                            rr.TimeColumn("sim_time", duration=t * TICK_SECONDS)],
                         columns=rr.TextLog.columns(text=[b[1] for b in buf], level=[b[2] for b in buf]))

    def _sample(self, tick: int, core: Any, *, replace: bool = False) -> None:
        """One row of raw counts for this tick: (tick, covered, coverable, moves of each robot in
        joining order, repeated moves); the fractions are computed per frame, vectorised (:meth:`_send_scalars`)."""
        rec, rows = core.recorder, self._rows
        if replace and rows and rows[-1][0] == tick:
            rows.pop()
        rows.append((tick, rec.covered_count, rec.coverable_count, [r.moves for r in rec.robots.values()],
                     rec.repeated_moves))
        self._robot_ids = rec.robots

    def _gate_changes(self, tick: int, planners: dict[str, Any]) -> None:
        seen = self._gates
        for rid, p in planners.items():
            stack = p.gate_stack  # compared in place: no tuple per robot and tick
            if seen.get(rid) != stack:  # a robot's first tick gives its (empty) overlay a row
                gates = p.gates
                seen[rid] = list(gates)
                self._g_buf.setdefault(rid, []).append((int(tick), gates))

    def _send_gates(self) -> None:
        """Every GATE change since the last frame, at its tick, as one column per robot (an empty
        row clears the overlay)."""
        rec = self.viz.recording
        if rec is None or not self._g_buf:
            return
        buf, self._g_buf = self._g_buf, {}
        s = self.cell_size
        for rid, changes in sorted(buf.items()):
            cells = np.asarray([c for _, g in changes for c in g], dtype=np.float64).reshape(-1, 2)
            n = len(cells)
            centres = np.stack([(cells[:, 1] + 0.5) * s, (cells[:, 0] + 0.5) * s], axis=1)
            t = np.asarray([tk for tk, _ in changes], dtype=np.int64)
            # colour and outline per cell in the same columns: no separate style row per robot
            cols = rr.Boxes2D.columns(centers=centres, half_sizes=np.full_like(centres, s * 0.45),
                                      colors=np.tile(np.asarray(robot_colour(rid), dtype=np.uint8), (n, 1)),
                                      radii=np.full(n, s * 0.06, dtype=np.float32))
            rec.send_columns(f"world/gates/{rr.escape_entity_path_part(rid)}",
                             indexes=[rr.TimeColumn("tick", sequence=t),
                                      rr.TimeColumn("sim_time", duration=t * TICK_SECONDS)],
                             columns=cols.partition([len(g) for _, g in changes]))

    def _send_scalars(self) -> None:
        """The scalar rows gathered since the last frame, one ``send_columns`` per series: coverage =
        covered / coverable and repetition = repeated moves / moves (never below 0), as
        ``RunRecorder.coverage_fraction`` and ``repetition_rate`` compute them."""
        rec, rows = self.viz.recording, self._rows
        if rec is None or not rows:
            return
        self._rows = []
        n = len(rows)
        ticks = np.fromiter((r[0] for r in rows), dtype=np.int64, count=n)
        covered = np.fromiter((r[1] for r in rows), dtype=np.float64, count=n)
        coverable = np.fromiter((r[2] for r in rows), dtype=np.float64, count=n)
        total = np.fromiter((sum(r[3]) for r in rows), dtype=np.float64, count=n)
        repeated = np.fromiter((r[4] for r in rows), dtype=np.float64, count=n)
        some = coverable > 0
        safe = np.where(some, coverable, 1.0)
        series = [("metrics/coverage", ticks, np.where(some, covered / safe, 1.0)),
                  ("metrics/repetition", ticks, np.where(total > 0, repeated / np.maximum(total, 1.0), 0.0))]
        for i, rid in enumerate(list(self._robot_ids)):
            have = [r for r in rows if len(r[3]) > i]  # a robot added mid-run has no earlier rows
            if have:
                self.viz.style_moves([rid])
                series.append((f"metrics/moves/{rr.escape_entity_path_part(rid)}",
                               ticks if len(have) == n else np.asarray([r[0] for r in have], dtype=np.int64),
                               np.asarray([r[3][i] for r in have], dtype=np.float64)))
        for path, t, values in series:
            rec.send_columns(path, indexes=[rr.TimeColumn("tick", sequence=t),
                                            rr.TimeColumn("sim_time", duration=t * TICK_SECONDS)],
                             columns=rr.Scalars.columns(scalars=values))

    def _scalars_from_report(self, tick: int, report: dict | None) -> None:
        if not report:
            return
        cov = report["covered_cells"] / report["coverable_cells"] if report["coverable_cells"] else 1.0
        self.viz.log_scalars(tick, sim_time=tick * TICK_SECONDS, coverage=cov,
                             repetition=report["repetition_rate"],
                             moves={r: x["moves"] for r, x in report["robots"].items()})

    def _frame(self, tick: int) -> None:
        viz, core, plan, s = self.viz, self._core, self.plan, self.cell_size
        st = tick * TICK_SECONDS
        self.frames += 1
        if self._grid is not None:
            viz.log_map(self._grid.array, s, tick, st)
        radius = self._radius(core)
        pose = getattr(core.engine, "pose", None)
        rec = core.recorder
        for rid, slot in core.slots.items():
            body = core.engine.state(rid)
            x, y = (pose(rid)[:2] if pose is not None else plan.centre(body.cell))
            planner = self._planners.get(rid)
            running = slot.status == Status.RUNNING.value
            phase = slot.status
            if running:  # the planner's phase in process; in the world process, the robot's announced one
                if planner is not None:
                    phase = planner.phase
                elif slot.announce is not None:
                    phase = slot.announce.phase
            target = None
            if running:
                if planner is not None and planner.route and planner.route_goal is not None:
                    target = tuple(planner.route_goal)
                elif slot.announce is not None and slot.announce.target is not None:
                    target = tuple(slot.announce.target)
            path = rec.robots[rid].path if rid in rec.robots else []
            key = (float(x), float(y), body.heading, phase, target, len(path))
            if self._robot_last.get(rid) != key:
                self._robot_last[rid] = key
                viz.log_robot(rid, x, y, body.heading, radius, phase=phase, target_cell=target, tick=tick,
                              sim_time=st, cell_size=s)
                self._trajectory(rid, path, (float(x), float(y)), radius)
        self._send_gates()
        self._send_scalars()
        self._send_events()

    def _trajectory(self, rid: str, path: list, here: tuple[float, float], radius: float) -> None:
        """The whole path (through every cell centre it drove, then where it is now), so a throttled
        frame never cuts a corner; only its corners are sent (a straight run is one segment) and the
        cells are converted once (the path only grows).  Logged over the adapter's sampled strip at
        the same time."""
        rec = self.viz.recording
        if rec is None or not path:
            return
        pts = trajectory_points(self._cells, rid, path, self.cell_size, here)
        rec.log(f"world/robots/{rr.escape_entity_path_part(rid)}/trajectory",
                rr.LineStrips2D([pts], colors=[robot_colour(rid)], radii=[radius * 0.08],
                                draw_order=_Z_TRAJ))


def trajectory_points(cache: dict, rid: str, path, cell_size: float, here) -> np.ndarray:
    """World points of a robot's trajectory: the corners of its path of cells (converted once and
    kept in ``cache``, since a path only grows), then ``here`` if it is not the last corner."""
    cells = cache.get(rid)
    done = 0 if cells is None else len(cells)
    if done < len(path):
        new = np.asarray(path[done:], dtype=np.float64).reshape(-1, 2)
        cells = new if cells is None else np.concatenate([cells, new])
        cache[rid] = cells
    pts = corners(cells)[:, ::-1] + 0.5
    pts *= cell_size
    if (pts[-1, 0], pts[-1, 1]) != tuple(here):
        pts = np.vstack([pts, np.asarray([here], dtype=np.float64)])
    return pts


def corners(points: np.ndarray) -> np.ndarray:
    """The points of a polyline where its direction changes, with its first and last point: the same
    line drawn, with each straight run as one segment (a repeated point is dropped)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 3:
        return pts
    d = np.diff(pts, axis=0)
    moving = np.any(d != 0, axis=1)
    if not moving.all():  # drop repeated points (a robot that did not move between two path entries)
        pts = pts[np.concatenate([[True], moving])]
        if len(pts) < 3:
            return pts
        d = np.diff(pts, axis=0)
    norm = d / np.linalg.norm(d, axis=1, keepdims=True)
    turn = np.any(np.abs(norm[1:] - norm[:-1]) > 1e-9, axis=1)
    keep = np.concatenate([[True], turn, [True]])
    return pts[keep]


def logger_from_args(args: argparse.Namespace, plan: Any, map_name: str,
                     process: str = "grid") -> RunLogger | None:
    """A RunLogger when a viewer option was given (recording id: ``--recording-id``, ``--run`` or
    :func:`default_recording_id`), else None.  Never raises (a bad sink disables logging)."""
    if not has_viewer_options(args):
        return None
    rid = getattr(args, "run", None) or default_recording_id(map_name)
    viz = Viz.from_args(args, recording_id=rid, process=process)
    if not viz.enabled:
        return None
    return RunLogger(viz, plan)


def hold_viewer(logger: RunLogger | None, *, wait: bool | None = None) -> None:
    """After a run with ``--serve-viewer`` whose web viewer this process serves: keep it up until
    Ctrl-C when stdin is a terminal (an in-process run ends long before anyone looks)."""
    if logger is None or logger.viz.server is None or logger.viz.server.proc is None:
        return
    if wait is None:
        wait = sys.stdin is not None and sys.stdin.isatty()
    if not wait:
        return
    rec = logger.viz.recording
    if rec is not None:
        rec.flush(timeout_sec=3.0)
    print(f"misc-sim: run finished; web viewer at {logger.viz.server.web_url} (Ctrl-C to stop)", file=sys.stderr)
    try:
        while logger.viz.server.proc.poll() is None:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
