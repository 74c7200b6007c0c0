"""Rerun logging for every process of a run: a thin adapter, no planner logic.

Every process (world, store, each agent, the in-process grid engine) builds one :class:`Viz` and logs
into the same recording: one application id (``misc``) and the run id as ``recording_id``, so the
viewer merges them into one timeline.  Each ``Viz`` owns an explicit ``rr.RecordingStream`` (never
the global one), so several can live in one process.  A disabled ``Viz`` (no sink asked for) does
nothing, and no method ever raises into the caller: a failure is logged once as a warning.

Command line (:func:`add_viewer_args`, defined in ``misc_mapstore.viz.options`` so that parsing them
never imports Rerun; a process imports this module only when one of them is given)::

    --viewer               spawn the native viewer (or reuse one on 127.0.0.1:9876); without a display
                           (no DISPLAY / WAYLAND_DISPLAY on Linux) print one message and go on
    --connect-viewer URL   stream to a running viewer / server, e.g. rerun+http://127.0.0.1:9876/proxy
    --serve-viewer PORT    serve the web viewer on http://ADDR:PORT and its gRPC proxy on ADDR:PORT+1;
                           both bound to ADDR = 127.0.0.1 unless --bind ADDR (a ``rerun --serve-web
                           --bind`` child process owned by this Viz; when ADDR:PORT+1 already answers,
                           e.g. another process of the run serves it, this one just connects)
    --bind ADDR            address for --serve-viewer (default 127.0.0.1)
    --rrd FILE             save the recording; ``{process}`` in FILE is replaced by the process name
                           (world, store, agent-3, ...), so several processes never write one file.
                           Without the placeholder FILE is used as given (one process).  The files of
                           one run share the recording id: open them together (``rerun a.rrd b.rrd``)
                           or merge them with :func:`merge_rrd`.
    --recording-id ID      default: the run id given by the caller

``misc-world run``, ``misc-mapstore`` and ``misc-agent`` each take these options (the recording id
defaults to their ``--run``), so an agent on another machine streams to the same viewer with
``--connect-viewer URL``.  ``misc-sim`` spawns or serves the viewer once and passes every child
:func:`child_viewer_argv`: ``--connect-viewer`` to that viewer, ``--recording-id`` = the run id, and
``--rrd FILE`` to every child when FILE holds ``{process}`` (``run-{process}.rrd``: ``run-world.rrd``,
``run-store.rrd``, ``run-agent-1.rrd`` ...), to the world only otherwise.

Entity paths (world units: x right, y down, origin top-left, see ``misc_world.floorplan.plan``), and who logs
them (world = ``misc-world run`` or the in-process engine, agent = ``misc-agent``, store =
``misc-mapstore``)::

    world/plan                        world: true floor plan: walls, polygons or blocked-cell outlines
                                      (static)
    world/plan/starts                 world: each robot's start cell (boxes labelled "start <id>"), where
                                      it really started (``--start``, the map's marks, free cells), an
                                      added robot's from its add's tick
    world/map                         world: shared map (the world's replica), SegmentationImage (pixel =
                                      cell) scaled by cell size, classes 0 unknown, 1 planned, 2 obstacle,
                                      3 covered
    world/gates/<id>                  a robot's GATE cells (boxes): its agent (the in-process engine: world)
    world/robots/<id>/disc            world: disc of the robot's true radius, label = id
    world/robots/<id>/heading         world: heading arrow
    world/robots/<id>/trajectory      world: the path driven so far (one strip)
    world/robots/<id>/target          world: target cell, the next cell its last action named (box)
    world/robots/<id>/phase           world: phase as a text label above the robot
    world/robots/<id>/goal            agent: where its trip in progress ends (route goal, box; cleared
                                      when it has none)
    agents/<id>/phase                 agent: its planner's phase, a TextLog line at each change
    agents/<id>/log                   agent: its planner's events (hand-over, gate-set R,C, gate-closed
                                      R,C), its end (done / stopped) and rejoins, as TextLog lines
    events                            world: TextLog of the run (join, hand-over, gate, kill, failure,
                                      add, stop, done)
    metrics/coverage                  world: covered / coverable (fraction)
    metrics/repetition                world: repetition rate
    metrics/moves/<id>                world: moves per robot
    store/map                         store: its merged map, SegmentationImage as world/map (about 1/s)
    store/stats/<name>                store: received, applied, rejected delta messages (Scalars)

Timelines: ``tick`` (sequence) and ``sim_time`` (duration, seconds) on every call that takes them.

Keeping logging off the planner's path: a log call costs about 0.1 ms, so the callers log the map and
the robots through a :class:`Throttle` (e.g. at most every 0.2 s of wall time) and force the last
frame at the end of the run::

    viz = Viz.from_args(args, recording_id=run_id, process="world")
    viz.log_floorplan(plan)
    viz.send_blueprint()
    throttle = Throttle(min_interval_s=0.2)
    ...
    if throttle.should_log(tick, force=finished):
        viz.log_map(grid.array, plan.cell_size, tick, sim_time)
    viz.close()
"""

from __future__ import annotations

import argparse
import functools
import logging
import math
import numbers
import os
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from misc_mapstore.protocol.cells import robot_order
from misc_mapstore.viz.options import (
    DEFAULT_BIND,
    AgentChanges,
    Throttle,
    rrd_path,
)
from misc_mapstore.viz.palette import (
    FAILED_COLOUR,
    STATE_COLOURS,
    STATE_LABELS,
    blocked_outline_segments,
    map_window,
    robot_colour,
)

log = logging.getLogger(__name__)

APP_ID = "misc"
DEFAULT_VIEWER_PORT = 9876

# draw order in the 2D view (higher on top)
_Z_MAP, _Z_GATES, _Z_PLAN, _Z_TRAJ, _Z_TARGET, _Z_DISC, _Z_HEADING = -10.0, 1.0, 5.0, 10.0, 12.0, 20.0, 21.0

# heading 0=N 1=E 2=S 3=W (misc_mapstore.protocol.messages) as unit vectors in world coordinates (y down)
_HEADING_VECTORS = ((0.0, -1.0), (1.0, 0.0), (0.0, 1.0), (-1.0, 0.0))


# --------------------------------------------------------------------------------------- arguments


def merge_rrd(inputs: Sequence[str | Path], output: str | Path, timeout_s: float = 60.0) -> None:
    """Merge several .rrd files (e.g. one per process of a run) into one with ``rerun rrd merge``."""
    cmd = [*_rerun_cli(), "rrd", "merge", *map(str, inputs), "-o", str(output)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=timeout_s, env=_child_env())




# --------------------------------------------------------------------------------------- processes


def _rerun_cli() -> list[str]:
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.is_file():
            return [str(exe)]
    except ImportError:
        pass
    return [sys.executable, "-m", "rerun_cli"]


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    # The viewer's usage analytics are skipped when CI is set (re_analytics); a run stays local.
    env.setdefault("CI", "1")
    return env


def _port_answers(host: str, port: int, timeout: float = 0.2) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _wait_port(host: str, port: int, proc: subprocess.Popen, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _port_answers(host, port):
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.05)
    return False


def _stop(proc: subprocess.Popen, timeout_s: float = 3.0) -> None:
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout_s)


def has_display() -> bool:
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _connect_host(bind: str) -> str:
    return "127.0.0.1" if bind in ("0.0.0.0", "", "::") else bind


def _grpc_url(host: str, port: int) -> str:
    host = f"[{host}]" if ":" in host else host
    return f"rerun+http://{host}:{port}/proxy"


class PortTaken(RuntimeError):
    """The gRPC proxy's port is another program's: no viewer is served there (nor in-process)."""


@dataclass
class ViewerServer:
    """A ``rerun --serve-web`` child: web viewer on ``web_port``, gRPC proxy on ``grpc_port``."""

    proc: subprocess.Popen | None
    bind: str
    web_port: int
    grpc_port: int

    @property
    def grpc_url(self) -> str:
        return _grpc_url(_connect_host(self.bind), self.grpc_port)

    @property
    def web_url(self) -> str:
        host = _connect_host(self.bind)
        return f"http://{host}:{self.web_port}/?url={self.grpc_url.replace('+', '%2B')}"

    def stop(self) -> None:
        if self.proc is not None:
            _stop(self.proc)


def start_viewer_server(web_port: int, bind: str = DEFAULT_BIND, *, grpc_port: int | None = None,
                        memory_limit: str = "25%", timeout_s: float = 15.0) -> ViewerServer:
    """Serve the web viewer and a gRPC proxy, both bound to ``bind``, in a child process.

    Rerun's in-process ``serve_web_viewer`` binds every interface, whereas the CLI's ``--bind``
    applies to both listeners.  When ``bind:grpc_port`` already answers, nothing is started (another
    process of the run serves it) and ``proc`` is None.  Raises RuntimeError when it cannot start.
    """
    grpc_port = web_port + 1 if grpc_port is None else grpc_port
    if _port_answers(_connect_host(bind), grpc_port):
        if _port_answers(_connect_host(bind), web_port):
            return ViewerServer(None, bind, web_port, grpc_port)
        # not a `rerun --serve-web` (it serves both ports): before, every process streamed into whatever
        # held the port (Rust "h2 protocol error" lines at each flush, no viewer)
        raise PortTaken(f"port {grpc_port} (--serve-viewer {web_port} + 1, the viewer's gRPC proxy) is in use by "
                        f"another program, and no Rerun web viewer answers on {web_port}")
    cmd = [*_rerun_cli(), "--serve-web", "--bind", bind, "--port", str(grpc_port),
           "--web-viewer-port", str(web_port), "--server-memory-limit", memory_limit]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=_child_env())
    if not _wait_port(_connect_host(bind), grpc_port, proc, timeout_s):
        _stop(proc)
        raise RuntimeError(f"rerun web viewer server did not start on {bind}:{web_port}/{grpc_port}")
    return ViewerServer(proc, bind, web_port, grpc_port)


def spawn_native_viewer(port: int = DEFAULT_VIEWER_PORT, bind: str = DEFAULT_BIND,
                        timeout_s: float = 15.0) -> str | None:
    """Make sure a native viewer listens on ``bind:port`` and return its gRPC URL (None: no display).

    A viewer already answering there is reused; a new one is detached (it outlives the run, the
    user closes it) and bound to ``bind`` (``rr.spawn`` would bind every interface).
    """
    url = _grpc_url(_connect_host(bind), port)
    if _port_answers(_connect_host(bind), port):
        return url
    if not has_display():
        print("misc: --viewer: no display (DISPLAY/WAYLAND_DISPLAY unset); continuing without the viewer. "
              "Use --serve-viewer PORT or --rrd FILE instead.", file=sys.stderr)
        return None
    cmd = [*_rerun_cli(), "--bind", bind, "--port", str(port), "--expect-data-soon"]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=_child_env(), start_new_session=True)
    if not _wait_port(_connect_host(bind), port, proc, timeout_s):
        print("misc: --viewer: the Rerun viewer did not start; continuing without it.", file=sys.stderr)
        return None
    return url


# --------------------------------------------------------------------------------------- adapter


def _safe(method):
    """No-op when disabled; never raise into the caller (warn once per Viz)."""

    @functools.wraps(method)
    def wrapper(self: Viz, *args, **kwargs):
        if self._rec is None:
            return None
        try:
            return method(self, *args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - logging must never break a run
            if not self._warned:
                self._warned = True
                log.warning("rerun logging failed in %s (%s: %s); further failures are silent",
                            method.__name__, type(exc).__name__, exc)
            return None

    return wrapper


def _part(robot: str) -> str:
    return rr.escape_entity_path_part(str(robot))


def _cell_box(cells: Iterable[Sequence[int]], s: float) -> tuple[np.ndarray, np.ndarray]:
    arr = np.asarray(list(cells), dtype=np.float64).reshape(-1, 2)
    centres = np.stack([(arr[:, 1] + 0.5) * s, (arr[:, 0] + 0.5) * s], axis=1)
    return centres, np.full_like(centres, s / 2.0)


def _heading_vector(heading: Any) -> tuple[float, float]:
    if isinstance(heading, numbers.Integral) and not isinstance(heading, bool):
        return _HEADING_VECTORS[int(heading) % 4]
    a = float(heading)
    return (math.cos(a), math.sin(a))


def _batcher_config() -> rr.ChunkBatcherConfig | None:
    """Rerun's micro-batching every 0.1 s unless RERUN_FLUSH_TICK_SECS says otherwise (a network sink
    would wake every 8 ms; the callers throttle their frames to 0.2 s anyway)."""
    if os.environ.get("RERUN_FLUSH_TICK_SECS"):
        return None
    from datetime import timedelta

    return rr.ChunkBatcherConfig(flush_tick=timedelta(seconds=0.1))


class Viz:
    """One process's handle on the run's Rerun recording (see the module docstring)."""

    def __init__(self, rec: rr.RecordingStream | None, process: str = "misc", *,
                 server: ViewerServer | None = None, connect_url: str | None = None,
                 rrd: str | None = None) -> None:
        self._rec = rec
        self.process = process
        self.server = server
        self.connect_url = connect_url  # the URL other processes pass as --connect-viewer
        self.rrd = rrd
        self._warned = False
        self._cell_size: float | None = None
        self._extent: tuple[float, float] | None = None
        self._window: tuple[tuple[float, float], tuple[float, float]] | None = None  # log_floorplan's view
        self._map_scale: dict[str, float] = {}  # map entity -> the cell size its transform scales by
        self._trajectories: dict[str, list[tuple[float, float]]] = {}
        self._styled: set[str] = set()  # moves series given their robot's colour

    # ---- construction

    @classmethod
    def disabled(cls, process: str = "misc") -> Viz:
        return cls(None, process)

    @classmethod
    def to_file(cls, path: str | Path, *, app_id: str = APP_ID, recording_id: str | None = None,
                process: str = "misc") -> Viz:
        """A Viz that only saves to ``path`` (tests, the in-process engine)."""
        ns = argparse.Namespace(rrd=str(path))
        return cls.from_args(ns, app_id=app_id, recording_id=recording_id, process=process)

    @classmethod
    def from_args(cls, args: argparse.Namespace, app_id: str = APP_ID, recording_id: str | None = None,
                  process: str = "misc") -> Viz:
        """Build from :func:`add_viewer_args` options; disabled when none asks for a sink.

        Never raises: a sink that cannot be set up is reported on stderr and left out.
        """
        viewer = bool(getattr(args, "viewer", False))
        connect = getattr(args, "connect_viewer", None)
        serve = getattr(args, "serve_viewer", None)
        bind = getattr(args, "bind", None) or DEFAULT_BIND
        rrd = getattr(args, "rrd", None)
        rid = getattr(args, "recording_id", None) or recording_id or str(uuid.uuid4())
        if not (viewer or connect or serve is not None or rrd):
            return cls.disabled(process)
        sinks: list[Any] = []
        server: ViewerServer | None = None
        connect_url: str | None = connect
        rrd_file: str | None = None
        try:
            if rrd:
                rrd_file = rrd_path(rrd, process)
                Path(rrd_file).parent.mkdir(parents=True, exist_ok=True)
                sinks.append(rr.FileSink(rrd_file))
            if connect:
                sinks.append(rr.GrpcSink(connect))
            if serve is not None:
                try:
                    server = start_viewer_server(int(serve), bind)
                    sinks.append(rr.GrpcSink(server.grpc_url))
                    connect_url = connect_url or server.grpc_url
                    print(f"misc: [{process}] Rerun web viewer: {server.web_url}  "
                          f"(other processes: --connect-viewer {server.grpc_url})", file=sys.stderr)
                except PortTaken as exc:
                    print(f"misc: [{process}] --serve-viewer: {exc}; continuing without the viewer (choose "
                          f"another PORT)", file=sys.stderr)
                except (RuntimeError, OSError) as exc:
                    # fall back to an in-process gRPC server, still bound (no web viewer page then)
                    port = int(serve) + 1
                    sink = rr.GrpcServerSink(bind, port)
                    sinks.append(sink)
                    connect_url = connect_url or _grpc_url(_connect_host(bind), port)
                    print(f"misc: [{process}] {exc}; serving gRPC only on {bind}:{port} "
                          f"(native viewer: rerun {connect_url})", file=sys.stderr)
            if viewer:
                url = spawn_native_viewer()
                if url is not None:
                    sinks.append(rr.GrpcSink(url))
                    connect_url = connect_url or url
            if not sinks:
                return cls.disabled(process)
            rec = rr.RecordingStream(app_id, recording_id=rid, batcher_config=_batcher_config())
            rec.set_sinks(*sinks)
        except Exception as exc:  # noqa: BLE001 - a viewer problem must not stop a run
            print(f"misc: [{process}] Rerun logging disabled: {type(exc).__name__}: {exc}", file=sys.stderr)
            if server is not None:
                server.stop()
            return cls.disabled(process)
        return cls(rec, process, server=server, connect_url=connect_url, rrd=rrd_file)

    @property
    def enabled(self) -> bool:
        return self._rec is not None

    @property
    def recording(self) -> rr.RecordingStream | None:
        return self._rec

    def close(self) -> None:
        """Flush, finish the .rrd file and stop a web viewer server this Viz started. Idempotent."""
        rec, self._rec = self._rec, None
        if rec is not None:
            try:
                rec.flush(timeout_sec=3.0)
                rec.disconnect()
            except Exception as exc:  # noqa: BLE001
                log.warning("rerun close failed: %s", exc)
        if self.server is not None:
            self.server.stop()
            self.server = None

    def __enter__(self) -> Viz:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- helpers

    def _time(self, tick: int | None, sim_time: float | None) -> None:
        rec = self._rec
        rec.reset_time()
        if tick is not None:
            rec.set_time("tick", sequence=int(tick))
        if sim_time is not None:
            rec.set_time("sim_time", duration=float(sim_time))

    def _static_map(self, cell_size: float, entity: str = "world/map") -> None:
        rec = self._rec
        if entity not in self._map_scale:
            ctx = rr.AnnotationContext(
                [rr.AnnotationInfo(id=i, label=STATE_LABELS[i], color=STATE_COLOURS[i]) for i in range(4)]
            )
            rec.log(entity, ctx, static=True)
        if self._map_scale.get(entity) != cell_size:
            rec.log(entity, rr.Transform3D(scale=[cell_size, cell_size, 1.0]), static=True)
            self._map_scale[entity] = cell_size

    # ---- what the processes log

    @_safe
    def log_floorplan(self, plan: Any, *, starts: bool = True) -> None:
        """The true floor plan (static): walls and polygons, or the outlines of blocked cells; with
        ``starts``, the plan's start marks too (static).  A run's logger passes ``starts=False`` and logs
        where its robots really started with :meth:`log_starts` (``--start``, free cells, added robots)."""
        s = float(plan.cell_size)
        self._cell_size = s
        rows, cols = plan.blocked.shape
        width, height = cols * s, rows * s
        strips: list[np.ndarray] = []
        radii: list[float] = []
        thin = s * 0.04  # line widths in cells: a ROS map's cells are 0.2 m (an absolute floor drew 5-cell walls)
        geom = getattr(plan, "geometry", None)
        if geom is not None:
            width, height = max(width, float(geom.width)), max(height, float(geom.height))
            for w in geom.walls:
                strips.append(np.array([w.a, w.b], dtype=np.float64))
                radii.append(max(float(w.thickness) / 2.0, thin))
            for poly in geom.polygons:
                pts = np.asarray(poly, dtype=np.float64)
                strips.append(np.vstack([pts, pts[:1]]))
                radii.append(thin)
            strips.append(np.array([[0, 0], [geom.width, 0], [geom.width, geom.height], [0, geom.height], [0, 0]],
                                   dtype=np.float64))
            radii.append(thin)
        else:
            for seg in blocked_outline_segments(plan.blocked, s):
                strips.append(seg)
                radii.append(thin)
        for a, b in sorted(getattr(plan, "edge_blocked", ()) or ()):
            # the border between 4-adjacent cells a and b
            (r0, c0), (r1, c1) = a, b
            if r0 == r1:  # side by side: vertical border at x = max(c) * s
                x = max(c0, c1) * s
                strips.append(np.array([[x, r0 * s], [x, (r0 + 1) * s]]))
            else:
                y = max(r0, r1) * s
                strips.append(np.array([[c0 * s, y], [(c0 + 1) * s, y]]))
            radii.append(thin * 2)
        self._extent = (width, height)
        if geom is None:  # open on the free cells and one around (a ROS map's blocked margin left out)
            r0, r1, c0, c1 = map_window(plan.blocked)
            self._window = ((c0 * s, c1 * s), (r0 * s, r1 * s))
        self._rec.log("world/plan", rr.LineStrips2D(strips, radii=radii, colors=[(30, 30, 30)],
                                                    draw_order=_Z_PLAN), static=True)
        marks = getattr(plan, "starts", {}) or {}
        if starts and marks:
            self._rec.log("world/plan/starts", self._starts_boxes(marks, s), static=True)

    def _starts_boxes(self, starts: dict, s: float) -> rr.Boxes2D:
        ids = sorted(starts, key=lambda i: robot_order(str(i)))
        centres, half = _cell_box([starts[i] for i in ids], s)
        return rr.Boxes2D(centers=centres, half_sizes=half * 0.6, labels=[f"start {i}" for i in ids],
                          colors=[robot_colour(i) for i in ids], draw_order=_Z_PLAN)

    @_safe
    def log_starts(self, starts: dict[str, Sequence[int]], cell_size: float | None = None,
                   tick: int | None = None, sim_time: float | None = None) -> None:
        """Each robot's start cell so far (``{id: (row, col)}``), a box labelled ``start <id>`` at
        ``world/plan/starts``, on the timeline: an added robot's start appears at its add's tick."""
        if not starts:
            return
        self._time(tick, sim_time)
        self._rec.log("world/plan/starts", self._starts_boxes(starts, float(cell_size or self._cell_size or 1.0)))

    @_safe
    def log_map(self, grid_array: Any, cell_size: float, tick: int | None = None,
                sim_time: float | None = None, *, entity: str = "world/map") -> None:
        """The shared map (a Grid or its (rows, cols) uint8 array) as a segmentation image at
        ``entity`` (the world's replica: ``world/map``; the store's own copy: ``store/map``)."""
        arr = np.ascontiguousarray(getattr(grid_array, "array", grid_array), dtype=np.uint8)
        s = float(cell_size)
        self._cell_size = s
        if self._extent is None:
            self._extent = (arr.shape[1] * s, arr.shape[0] * s)
        self._static_map(s, entity)
        self._time(tick, sim_time)
        self._rec.log(entity, rr.SegmentationImage(arr, opacity=0.8, draw_order=_Z_MAP))

    @_safe
    def log_gates(self, robot: str, cells: Iterable[Sequence[int]], cell_size: float | None = None,
                  tick: int | None = None, sim_time: float | None = None) -> None:
        """A robot's GATE cells (an empty list clears them)."""
        s = float(cell_size or self._cell_size or 1.0)
        self._time(tick, sim_time)
        path = f"world/gates/{_part(robot)}"
        cells = list(cells)
        if not cells:
            self._rec.log(path, rr.Clear(recursive=False))
            return
        centres, half = _cell_box(cells, s)
        self._rec.log(path, rr.Boxes2D(centers=centres, half_sizes=half * 0.9, colors=[robot_colour(robot)],
                                       radii=[s * 0.06], labels=["GATE"] * len(cells),
                                       show_labels=False, draw_order=_Z_GATES))

    @_safe
    def log_robot(self, robot: str, x: float, y: float, heading: Any, radius: float,
                  phase: str | None = None, target_cell: Sequence[int] | None = None,
                  tick: int | None = None, sim_time: float | None = None,
                  cell_size: float | None = None) -> None:
        """A robot: disc of its radius (label = id), heading arrow (int 0=N..3=W or radians, x right
        y down), its trajectory so far, its phase as text and its target cell."""
        rid = str(robot)
        base = f"world/robots/{_part(rid)}"
        x, y, radius = float(x), float(y), float(radius)
        colour = FAILED_COLOUR if phase is not None and str(phase) == "failed" else robot_colour(rid)
        rec = self._rec
        self._time(tick, sim_time)
        rec.log(f"{base}/disc", rr.Points2D([[x, y]], radii=[radius], colors=[colour], labels=[rid],
                                            show_labels=True, draw_order=_Z_DISC))
        dx, dy = _heading_vector(heading)
        rec.log(f"{base}/heading", rr.Arrows2D(origins=[[x, y]], vectors=[[dx * radius, dy * radius]],
                                               colors=[(255, 255, 255)], radii=[radius * 0.12],
                                               draw_order=_Z_HEADING))
        traj = self._trajectories.setdefault(rid, [])
        if not traj or traj[-1] != (x, y):
            traj.append((x, y))
            rec.log(f"{base}/trajectory", rr.LineStrips2D([traj], colors=[robot_colour(rid)],
                                                          radii=[radius * 0.08], draw_order=_Z_TRAJ))
        if phase is not None:
            rec.log(f"{base}/phase", rr.Points2D([[x, y - radius * 1.4]], radii=[0.01], colors=[colour],
                                                 labels=[f"{rid}: {phase}"], show_labels=True,
                                                 draw_order=_Z_DISC))
        if target_cell is not None:
            s = float(cell_size or self._cell_size or 2.0 * radius)
            centres, half = _cell_box([target_cell], s)
            rec.log(f"{base}/target", rr.Boxes2D(centers=centres, half_sizes=half * 0.7, colors=[colour],
                                                 radii=[s * 0.04], draw_order=_Z_TARGET))
        else:
            rec.log(f"{base}/target", rr.Clear(recursive=False))

    def trajectory(self, robot: str) -> list[tuple[float, float]]:
        """The positions logged for a robot so far (world units)."""
        return list(self._trajectories.get(str(robot), ()))

    @_safe
    def log_event(self, text: str, tick: int | None = None, level: str = "INFO",
                  sim_time: float | None = None) -> None:
        """One line of the run's event log (join, hand-over, GATE, kill, failure, add, stop, done)."""
        self._time(tick, sim_time)
        self._rec.log("events", rr.TextLog(str(text), level=str(level).upper()))

    @_safe
    def log_scalars(self, tick: int | None = None, *, sim_time: float | None = None,
                    coverage: float | None = None, repetition: float | None = None,
                    moves: dict[str, int] | None = None, **extra: float) -> None:
        """Time series: coverage fraction, repetition rate, moves per robot, any ``extra`` name=value."""
        self._time(tick, sim_time)
        rec = self._rec
        if coverage is not None:
            rec.log("metrics/coverage", rr.Scalars(float(coverage)))
        if repetition is not None:
            rec.log("metrics/repetition", rr.Scalars(float(repetition)))
        self.style_moves(moves or ())
        for robot, n in sorted((moves or {}).items()):
            rec.log(f"metrics/moves/{_part(robot)}", rr.Scalars(float(n)))
        for name, value in sorted(extra.items()):
            rec.log(f"metrics/{_part(name)}", rr.Scalars(float(value)))

    @_safe
    def style_moves(self, robots: Iterable[str]) -> None:
        """Draw ``metrics/moves/<id>`` in the robot's own colour (its disc's, its path's), named
        ``robot <id>`` in the legend; once per robot (static).  Without it Rerun picks the series'
        colours itself, unrelated to the robots'."""
        for robot in robots:
            rid = str(robot)
            if rid in self._styled:
                continue
            self._styled.add(rid)
            self._rec.log(f"metrics/moves/{_part(rid)}",
                          rr.SeriesLines(colors=[robot_colour(rid)], names=[f"robot {rid}"]), static=True)

    @_safe
    def send_blueprint(self, width: float | None = None, height: float | None = None) -> None:
        """Open on a 2D view of the whole plan (of its free cells and one cell around when a wide
        blocked margin surrounds them: a ROS map), the time series and the event log (send once, from
        the world; call after log_floorplan or log_map so the extent is known)."""
        window = self._window if width is None or height is None else None
        if width is None or height is None:
            width, height = self._extent or (None, None)
        bounds = None
        if width is not None and height is not None:
            bounds = rrb.VisualBounds2D(x_range=[0.0, float(width)], y_range=[0.0, float(height)])
        if window is not None:  # log_floorplan's window: the free cells and one around
            (x0, x1), (y0, y1) = window
            bounds = rrb.VisualBounds2D(x_range=[float(x0), float(x1)], y_range=[float(y0), float(y1)])
        blueprint = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Tabs(
                    rrb.Spatial2DView(origin="world", name="floor plan", visual_bounds=bounds),
                    rrb.Spatial2DView(origin="store", name="store map", visual_bounds=bounds),
                    active_tab=0,
                ),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="metrics", contents=["metrics/coverage", "metrics/repetition"],
                                       name="coverage / repetition"),
                    rrb.TimeSeriesView(origin="metrics/moves", name="moves per robot"),
                    rrb.Tabs(
                        rrb.TextLogView(origin="events", name="events"),
                        rrb.TextLogView(origin="agents", name="agents"),
                        rrb.TimeSeriesView(origin="store/stats", name="store"),
                        active_tab=0,
                    ),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )
        self._rec.send_blueprint(blueprint)


# --------------------------------------------------------------------------------------- process views


def _time_columns(rows: Sequence[tuple]) -> list[rr.TimeColumn]:
    """``tick`` and ``sim_time`` index columns of buffered rows whose first two fields are (tick, sim_time)."""
    ticks = np.asarray([r[0] for r in rows], dtype=np.int64)
    sim = np.asarray([r[1] for r in rows], dtype=np.float64)
    return [rr.TimeColumn("tick", sequence=ticks), rr.TimeColumn("sim_time", duration=sim)]


class _View:
    """What the process views share: a Viz, a Throttle, warn once, never raise into the caller."""

    def __init__(self, viz: Viz, throttle: Throttle) -> None:
        self.viz = viz
        self.throttle = throttle
        self.frames = 0
        self._warned = False

    @property
    def enabled(self) -> bool:
        return self.viz.enabled

    def _warn(self, exc: Exception) -> None:
        if not self._warned:
            self._warned = True
            log.warning("rerun logging of %s failed (%s: %s); further failures are silent", self.viz.process,
                        type(exc).__name__, exc)


class AgentView(_View):
    """An agent's own part of the run's recording: its phase, its route goal, its GATE cells and its
    planner's events (entity paths ``agents/<id>/phase``, ``agents/<id>/log``, ``world/gates/<id>``,
    ``world/robots/<id>/goal``; the world logs the robot's body, target, phase label and the run's
    events, so nothing here repeats it).

    The agent records into an :class:`AgentChanges` (no Rerun needed; a compare per tick); this view,
    once built, becomes its ``sink``: the changes' throttle (default at most every 0.25 s of wall
    time) asks it to :meth:`flush`, which sends what was gathered as columns at each change's own
    tick, so a throttled recording still holds every change.  :meth:`close` sends the rest and closes
    the Viz.
    """

    def __init__(self, viz: Viz, changes: AgentChanges | str, cell_size: float | None = None) -> None:
        changes = changes if isinstance(changes, AgentChanges) else AgentChanges(str(changes))
        super().__init__(viz, changes.throttle)
        self.changes = changes
        if cell_size:
            changes.cell_size = float(cell_size)
        self.robot = changes.robot
        part = _part(self.robot)
        self.paths = {"phase": f"agents/{part}/phase", "log": f"agents/{part}/log",
                      "gates": f"world/gates/{part}", "goal": f"world/robots/{part}/goal"}
        if viz.enabled:
            self._warm()
            changes.sink = self

    def _warm(self) -> None:
        """Build (not send) one of each column kind: their first use costs tens of milliseconds, paid
        here (the setup thread) rather than in the first frame (the agent's loop)."""
        try:
            rows = [(0, 0.0, "x", "INFO")]
            _time_columns(rows)
            rr.TextLog.columns(text=["x"], level=["INFO"])
            rr.Boxes2D.columns(centers=np.zeros((1, 2)), half_sizes=np.ones((1, 2)),
                               colors=np.zeros((1, 3), dtype=np.uint8),
                               radii=np.ones(1, dtype=np.float32)).partition([1])
        except Exception as exc:  # noqa: BLE001
            self._warn(exc)

    def step(self, *args: Any, **kwargs: Any) -> None:
        """:meth:`AgentChanges.step` (then a flush when the throttle says so)."""
        self.changes.step(*args, **kwargs)

    def note(self, *args: Any, **kwargs: Any) -> None:
        self.changes.note(*args, **kwargs)

    def flush(self) -> None:
        """Send what was gathered since the last frame (never raises)."""
        rec = self.viz.recording
        if rec is None or not self.changes.pending():
            return
        rows = self.changes.take()
        self.frames += 1
        try:
            self._send(rec, rows)
        except Exception as exc:  # noqa: BLE001 - logging must never break a run
            self._warn(exc)

    def _send(self, rec: rr.RecordingStream, rows: dict[str, list[tuple]]) -> None:
        if rows["phase"]:
            r = rows["phase"]
            rec.send_columns(self.paths["phase"], indexes=_time_columns(r),
                             columns=rr.TextLog.columns(text=[x[2] for x in r], level=["INFO"] * len(r)))
        if rows["log"]:
            r = rows["log"]
            rec.send_columns(self.paths["log"], indexes=_time_columns(r),
                             columns=rr.TextLog.columns(text=[x[2] for x in r], level=[x[3] for x in r]))
        colour = np.asarray(robot_colour(self.robot), dtype=np.uint8)
        s = float(self.changes.cell_size or 1.0)
        for name, half, radius in (("gates", 0.45, 0.06), ("goal", 0.3, 0.1)):
            r = rows[name]
            if not r:
                continue
            # one partition per change (an empty one clears the boxes)
            sets = [x[2] if name == "gates" else ((x[2],) if x[2] is not None else ()) for x in r]
            cells = np.asarray([c for cs in sets for c in cs], dtype=np.float64).reshape(-1, 2)
            n = len(cells)
            centres = np.stack([(cells[:, 1] + 0.5) * s, (cells[:, 0] + 0.5) * s], axis=1)
            cols = rr.Boxes2D.columns(centers=centres, half_sizes=np.full_like(centres, s * half),
                                      colors=np.tile(colour, (n, 1)),
                                      radii=np.full(n, s * radius, dtype=np.float32))
            rec.send_columns(self.paths[name], indexes=_time_columns(r),
                             columns=cols.partition([len(cs) for cs in sets]))

    def close(self) -> None:
        """Send the rest and close the Viz (flush the .rrd).  Idempotent."""
        self.changes.sink = None
        self.flush()
        self.viz.close()


class StoreView(_View):
    """The store's part of the run's recording: its own copy of the map as a segmentation image at
    ``store/map`` (the true merged map, against the world's replica at ``world/map``) and its counters
    at ``store/stats/<name>`` (received, applied, rejected delta messages), at most once per
    :class:`Throttle` interval (default 1 s), the map only when the store applied something since.
    The ``tick`` is the run's latest known one (the store follows ``Progress``)."""

    def __init__(self, viz: Viz, cell_size: float, *, throttle: Throttle | None = None) -> None:
        super().__init__(viz, throttle if throttle is not None else Throttle(min_interval_s=1.0))
        self.cell_size = float(cell_size) if cell_size and cell_size > 0 else 1.0
        self._applied: int | None = None
        if viz.enabled:
            viz._static_map(self.cell_size, "store/map")  # the annotation context's first use is slow

    def update(self, tick: int | None, sim_time: float | None, stats: dict[str, int],
               grid: Callable[[], Any], *, force: bool = False) -> None:
        """Log ``stats`` and (when ``stats['applied']`` moved, or forced) the map ``grid()`` returns (a
        Grid, a (rows, cols) uint8 array or a Snapshot), when the throttle says so or ``force``."""
        if not self.viz.enabled or not self.throttle.should_log(tick, force=force):
            return
        try:
            self.frames += 1
            applied = stats.get("applied")
            if force or applied != self._applied:
                self._applied = applied
                g = grid()
                if hasattr(g, "cells") and hasattr(g, "versions"):  # a Snapshot
                    g = g.array()
                self.viz.log_map(g, self.cell_size, tick, sim_time, entity="store/map")
            rec = self.viz.recording
            if rec is None:
                return
            self.viz._time(tick, sim_time)
            for name, value in sorted(stats.items()):
                rec.log(f"store/stats/{_part(name)}", rr.Scalars(float(value)))
        except Exception as exc:  # noqa: BLE001
            self._warn(exc)

    def close(self) -> None:
        self.viz.close()


def recordings(path: str | Path) -> list[tuple[str, str]]:
    """(application id, recording id) of each recording in an .rrd file."""

    return [(e.application_id, e.recording_id) for e in _reader(path).recordings()]


def _reader(path: str | Path):
    """An ``RrdReader``; a file without a footer (a live stream saved by ``rerun --save``) is read by
    a whole-file scan, which Rerun warns about: expected here, not warned."""
    import warnings

    import rerun.chunk as rc

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        return rc.RrdReader(str(path))


# --------------------------------------------------------------------------------------- reading back


@dataclass
class RrdRow:
    """One logged row: its tick (None for static or untimed rows) and its components by name."""

    tick: int | None
    components: dict[str, Any]


def read_rrd(path: str | Path) -> dict[str, list[RrdRow]]:
    """The rows of the first recording in an .rrd file, by entity path (no leading '/'), each
    entity's timed rows in tick order after its static rows.  For tests and offline checks."""

    out: dict[str, list[RrdRow]] = {}
    reader = _reader(path)
    try:
        chunks = reader.store().stream().to_chunks()
    except RuntimeError:  # a stream saved without a footer (``rerun --save``, a writer still running)
        chunks = reader.stream().to_chunks()
    for chunk in chunks:
        rb = chunk.to_record_batch()
        names = [n for n in rb.schema.names if ":" in n]
        ticks = rb.column("tick").to_pylist() if "tick" in rb.schema.names else [None] * rb.num_rows
        cols = {n: rb.column(n).to_pylist() for n in names}
        rows = out.setdefault(chunk.entity_path.lstrip("/"), [])
        for i in range(rb.num_rows):
            rows.append(RrdRow(ticks[i], {n: cols[n][i] for n in names if cols[n][i] is not None}))
    for rows in out.values():
        rows.sort(key=lambda r: (r.tick is not None, r.tick if r.tick is not None else 0))
    return out


def last_component(rows: list[RrdRow], name: str) -> Any:
    """The last value of one component (e.g. 'Scalars:scalars') among an entity's rows."""
    for row in reversed(rows):
        if name in row.components:
            return row.components[name]
    raise KeyError(name)


def last_scalar(contents: dict[str, list[RrdRow]], entity: str) -> float:
    return float(last_component(contents[entity], "Scalars:scalars")[0])


def series_style(contents: dict[str, list[RrdRow]], entity: str) -> tuple[tuple[int, int, int], str]:
    """The (RGB colour, legend name) a time series at ``entity`` is drawn with (its SeriesLines)."""
    (packed,) = last_component(contents[entity], "SeriesLines:colors")
    (name,) = last_component(contents[entity], "SeriesLines:names")
    return ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255), name


def last_map(contents: dict[str, list[RrdRow]], entity: str = "world/map") -> np.ndarray:
    """The last segmentation image logged at ``entity`` as a (rows, cols) uint8 array."""
    rows = contents[entity]
    buf = last_component(rows, "SegmentationImage:buffer")[0]
    fmt = last_component(rows, "SegmentationImage:format")[0]
    return np.asarray(buf, dtype=np.uint8).reshape(fmt["height"], fmt["width"])
