"""Rerun logging for every process of a run: a thin adapter, no planner logic.

Every process (world, store, each agent, the in-process grid engine) builds one :class:`Viz` and logs
into the same recording: one application id (``misc``) and the run id as ``recording_id``, so the
viewer merges them into one timeline.  Each ``Viz`` owns an explicit ``rr.RecordingStream`` (never
the global one), so several can live in one process.  A disabled ``Viz`` (no sink asked for) does
nothing, and no method ever raises into the caller: a failure is logged once as a warning.

Command line (:func:`add_viewer_args`)::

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

Entity paths (world units: x right, y down, origin top-left, see ``misc_world.plan``)::

    world/plan                        true floor plan: walls, polygons or blocked-cell outlines (static)
    world/map                         shared map, SegmentationImage (pixel = cell) scaled by cell size,
                                      classes 0 unknown, 1 planned, 2 obstacle, 3 covered
    world/gates/<id>                  a robot's GATE cells (boxes)
    world/robots/<id>/disc            disc of the robot's true radius, label = id
    world/robots/<id>/heading         heading arrow
    world/robots/<id>/trajectory      the positions logged so far (one strip)
    world/robots/<id>/target          target cell (box)
    world/robots/<id>/phase           phase as a text label above the robot
    events                            TextLog (join, hand-over, gate, kill, failure, add, stop, done)
    metrics/coverage                  covered / coverable (fraction)
    metrics/repetition                repetition rate
    metrics/moves/<id>                moves per robot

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
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

log = logging.getLogger(__name__)

APP_ID = "misc"
DEFAULT_VIEWER_PORT = 9876
DEFAULT_BIND = "127.0.0.1"

# cell states (misc_mapstore.lattice) -> label, colour; shared with misc_world.figure
STATE_LABELS = ("unknown", "planned", "obstacle", "covered")
STATE_COLOURS: tuple[tuple[int, int, int], ...] = (
    (235, 235, 235),  # unknown: very light grey
    (250, 214, 120),  # planned: light amber
    (110, 110, 110),  # obstacle: grey
    (150, 210, 150),  # covered: light green
)
ROBOT_COLOURS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),  # blue
    (214, 39, 40),  # red
    (44, 160, 44),  # green
    (148, 103, 189),  # purple
    (255, 127, 14),  # orange
    (23, 190, 207),  # cyan
    (140, 86, 75),  # brown
    (227, 119, 194),  # pink
    (188, 189, 34),  # olive
)
FAILED_COLOUR = (60, 60, 60)

# draw order in the 2D view (higher on top)
_Z_MAP, _Z_GATES, _Z_PLAN, _Z_TRAJ, _Z_TARGET, _Z_DISC, _Z_HEADING = -10.0, 1.0, 5.0, 10.0, 12.0, 20.0, 21.0

# heading 0=N 1=E 2=S 3=W (misc_mapstore.messages) as unit vectors in world coordinates (y down)
_HEADING_VECTORS = ((0.0, -1.0), (1.0, 0.0), (0.0, 1.0), (-1.0, 0.0))


def robot_colour(robot: str) -> tuple[int, int, int]:
    """A stable colour per robot id: "1" is the first palette colour, others by a stable hash."""
    r = str(robot)
    index = int(r) - 1 if r.isdigit() and int(r) > 0 else zlib.crc32(r.encode())
    return ROBOT_COLOURS[index % len(ROBOT_COLOURS)]


# --------------------------------------------------------------------------------------- arguments


def add_viewer_args(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the Rerun options (see the module docstring) to a parser; returns the parser."""
    g = parser.add_argument_group("Rerun viewer")
    g.add_argument("--viewer", action="store_true", help="spawn the native Rerun viewer")
    g.add_argument("--connect-viewer", metavar="URL", default=None,
                   help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    g.add_argument("--serve-viewer", metavar="PORT", type=int, default=None,
                   help="serve the web viewer on PORT and its gRPC proxy on PORT+1 (bound to --bind)")
    g.add_argument("--bind", metavar="ADDR", default=DEFAULT_BIND,
                   help="address --serve-viewer binds (default 127.0.0.1)")
    g.add_argument("--rrd", metavar="FILE", default=None,
                   help="save the recording to FILE; '{process}' in FILE becomes the process name")
    g.add_argument("--recording-id", metavar="ID", default=None, help="Rerun recording id (default: run id)")
    return parser


def viewer_argv(args: argparse.Namespace, process: str | None = None) -> list[str]:
    """The Rerun options of ``args`` as a command line to pass on to a child process.

    ``--viewer`` and ``--serve-viewer`` are not passed on (the parent spawns or serves once and the
    children connect): pass ``connect_url`` via ``--connect-viewer`` instead, see :attr:`Viz.connect_url`.
    """
    out: list[str] = []
    if getattr(args, "connect_viewer", None):
        out += ["--connect-viewer", args.connect_viewer]
    if getattr(args, "rrd", None):
        out += ["--rrd", args.rrd]
    if getattr(args, "recording_id", None):
        out += ["--recording-id", args.recording_id]
    return out


def rrd_path(pattern: str, process: str) -> str:
    """The file a process writes for ``--rrd pattern``: ``{process}`` replaced, else as given."""
    return pattern.replace("{process}", process) if "{process}" in pattern else pattern


def merge_rrd(inputs: Sequence[str | Path], output: str | Path, timeout_s: float = 60.0) -> None:
    """Merge several .rrd files (e.g. one per process of a run) into one with ``rerun rrd merge``."""
    cmd = [*_rerun_cli(), "rrd", "merge", *map(str, inputs), "-o", str(output)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=timeout_s, env=_child_env())


# --------------------------------------------------------------------------------------- throttle


@dataclass
class Throttle:
    """Decide when to log something costly (the map, the robots): ``should_log(tick)``.

    True on the first call, when ``force`` is set (log the final frame!), when ``every_ticks`` ticks
    have passed since the last True, or when ``min_interval_s`` of wall time has. With both limits
    None it is always True.  Use ``every_ticks`` alone for a recording that is the same every run.
    """

    min_interval_s: float | None = 0.2
    every_ticks: int | None = None
    clock: Callable[[], float] = time.monotonic
    _last_wall: float | None = field(default=None, init=False, repr=False)
    _last_tick: int | None = field(default=None, init=False, repr=False)

    def should_log(self, tick: int | None = None, *, force: bool = False) -> bool:
        now = self.clock()
        ok = force or self._last_wall is None or (self.min_interval_s is None and self.every_ticks is None)
        if not ok and self.every_ticks is not None and tick is not None and self._last_tick is not None:
            ok = tick - self._last_tick >= self.every_ticks
        if not ok and self.min_interval_s is not None:
            ok = now - self._last_wall >= self.min_interval_s
        if ok:
            self._last_wall = now
            self._last_tick = tick
        return ok


MapThrottle = Throttle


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
        return ViewerServer(None, bind, web_port, grpc_port)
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


def blocked_outline_segments(blocked: np.ndarray, cell_size: float) -> list[np.ndarray]:
    """Outlines of the blocked cells (outside counts as blocked) as merged straight segments.

    Each maximal run of cell edges between a blocked and a free cell becomes one segment, so a map
    gives a few hundred segments, not one entity per cell.
    """
    b = np.pad(np.asarray(blocked, dtype=bool), 1, constant_values=True)
    s = float(cell_size)
    segs: list[np.ndarray] = []
    # horizontal edges: between padded rows i and i+1 -> y = i * s (grid row i is padded row i+1)
    horiz = b[:-1, 1:-1] != b[1:, 1:-1]
    for i, row in enumerate(horiz):
        for start, stop in _runs(row):
            segs.append(np.array([[start * s, i * s], [stop * s, i * s]]))
    vert = b[1:-1, :-1] != b[1:-1, 1:]
    for j, col in enumerate(vert.T):
        for start, stop in _runs(col):
            segs.append(np.array([[j * s, start * s], [j * s, stop * s]]))
    return segs


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True as (start, stop) index pairs."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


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
        self._map_scale: float | None = None
        self._map_static_done = False
        self._trajectories: dict[str, list[tuple[float, float]]] = {}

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
            rec = rr.RecordingStream(app_id, recording_id=rid)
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

    def _static_map(self, cell_size: float) -> None:
        rec = self._rec
        if not self._map_static_done:
            ctx = rr.AnnotationContext(
                [rr.AnnotationInfo(id=i, label=STATE_LABELS[i], color=STATE_COLOURS[i]) for i in range(4)]
            )
            rec.log("world/map", ctx, static=True)
            self._map_static_done = True
        if self._map_scale != cell_size:
            rec.log("world/map", rr.Transform3D(scale=[cell_size, cell_size, 1.0]), static=True)
            self._map_scale = cell_size

    # ---- what the processes log

    @_safe
    def log_floorplan(self, plan: Any) -> None:
        """The true floor plan (static): walls and polygons, or the outlines of blocked cells."""
        s = float(plan.cell_size)
        self._cell_size = s
        rows, cols = plan.blocked.shape
        width, height = cols * s, rows * s
        strips: list[np.ndarray] = []
        radii: list[float] = []
        thin = max(s * 0.04, 0.5)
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
        self._rec.log("world/plan", rr.LineStrips2D(strips, radii=radii, colors=[(30, 30, 30)],
                                                    draw_order=_Z_PLAN), static=True)
        starts = getattr(plan, "starts", {}) or {}
        if starts:
            ids = sorted(starts)
            centres, half = _cell_box([starts[i] for i in ids], s)
            self._rec.log("world/plan/starts", rr.Boxes2D(centers=centres, half_sizes=half * 0.6,
                                                          labels=[f"start {i}" for i in ids],
                                                          colors=[robot_colour(i) for i in ids],
                                                          draw_order=_Z_PLAN), static=True)

    @_safe
    def log_map(self, grid_array: Any, cell_size: float, tick: int | None = None,
                sim_time: float | None = None) -> None:
        """The shared map (a Grid or its (rows, cols) uint8 array) as a segmentation image."""
        arr = np.ascontiguousarray(getattr(grid_array, "array", grid_array), dtype=np.uint8)
        s = float(cell_size)
        self._cell_size = s
        if self._extent is None:
            self._extent = (arr.shape[1] * s, arr.shape[0] * s)
        self._static_map(s)
        self._time(tick, sim_time)
        self._rec.log("world/map", rr.SegmentationImage(arr, opacity=0.8, draw_order=_Z_MAP))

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
                                       radii=[max(s * 0.06, 0.5)], labels=["GATE"] * len(cells),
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
                                                          radii=[max(radius * 0.08, 0.3)], draw_order=_Z_TRAJ))
        if phase is not None:
            rec.log(f"{base}/phase", rr.Points2D([[x, y - radius * 1.4]], radii=[0.01], colors=[colour],
                                                 labels=[f"{rid}: {phase}"], show_labels=True,
                                                 draw_order=_Z_DISC))
        if target_cell is not None:
            s = float(cell_size or self._cell_size or 2.0 * radius)
            centres, half = _cell_box([target_cell], s)
            rec.log(f"{base}/target", rr.Boxes2D(centers=centres, half_sizes=half * 0.7, colors=[colour],
                                                 radii=[max(s * 0.04, 0.3)], draw_order=_Z_TARGET))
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
        for robot, n in sorted((moves or {}).items()):
            rec.log(f"metrics/moves/{_part(robot)}", rr.Scalars(float(n)))
        for name, value in sorted(extra.items()):
            rec.log(f"metrics/{_part(name)}", rr.Scalars(float(value)))

    @_safe
    def send_blueprint(self, width: float | None = None, height: float | None = None) -> None:
        """Open on a 2D view of the whole plan, the time series and the event log (send once, from
        the world; call after log_floorplan or log_map so the extent is known)."""
        if width is None or height is None:
            width, height = self._extent or (None, None)
        bounds = None
        if width is not None and height is not None:
            bounds = rrb.VisualBounds2D(x_range=[0.0, float(width)], y_range=[0.0, float(height)])
        blueprint = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Spatial2DView(origin="world", name="floor plan", visual_bounds=bounds),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="metrics", contents=["metrics/coverage", "metrics/repetition"],
                                       name="coverage / repetition"),
                    rrb.TimeSeriesView(origin="metrics/moves", name="moves per robot"),
                    rrb.TextLogView(origin="events", name="events"),
                ),
                column_shares=[3, 2],
            ),
            collapse_panels=True,
        )
        self._rec.send_blueprint(blueprint)


# --------------------------------------------------------------------------------------- reading back


@dataclass
class RrdRow:
    """One logged row: its tick (None for static or untimed rows) and its components by name."""

    tick: int | None
    components: dict[str, Any]


def read_rrd(path: str | Path) -> dict[str, list[RrdRow]]:
    """The rows of the first recording in an .rrd file, by entity path (no leading '/'), each
    entity's timed rows in tick order after its static rows.  For tests and offline checks."""
    import rerun.chunk as rc

    out: dict[str, list[RrdRow]] = {}
    for chunk in rc.RrdReader(str(path)).store().stream().to_chunks():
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


def last_map(contents: dict[str, list[RrdRow]], entity: str = "world/map") -> np.ndarray:
    """The last segmentation image logged at ``entity`` as a (rows, cols) uint8 array."""
    rows = contents[entity]
    buf = last_component(rows, "SegmentationImage:buffer")[0]
    fmt = last_component(rows, "SegmentationImage:format")[0]
    return np.asarray(buf, dtype=np.uint8).reshape(fmt["height"], fmt["width"])
