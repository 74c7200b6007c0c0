"""``misc-ros2``: a ROS 2 view of a MISC run, on rmw_zenoh key expressions and/or in an MCAP file.

It joins a run like a viewer (a Zenoh client of the run's router, ``--connect``): a replica of the
shared map (the robots' deltas, synced with the store), the world's observations (each robot's cell
and heading per tick), progress and report; it writes nothing the run reads, so the world's clock and
the robots do not wait for it, and it can run on any machine that reaches the router, started before
or during the run.  See ``misc_world.ros2.view`` for the topics, ``...publish`` for the Zenoh side and
``...record`` for ``--mcap``.

It ends (status 0) ``--linger`` seconds after the run's report (the last map stays answerable to
late subscribers meanwhile), when the world's liveliness token has gone for 10 s without a report, its
router link up (status 1; a router restart, which takes the token with it, is waited for up to 120 s), on
SIGINT/SIGTERM, or after ``--timeout`` seconds.  ``misc/<run>/ros2`` is its liveliness token: it is
declared once every subscription is in place (misc-sim waits for it before it starts the robots); it
also prints ``misc-ros2: ready`` on stdout then (misc-world --mcap waits for that line); its log goes
to stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import queue
import signal
import sys
import threading
import time
from collections.abc import Sequence

from misc_mapstore.cli_args import OneLineParser, log_level, nonneg_float, positive_float
from misc_mapstore.lifeline import stop_on_signals

log = logging.getLogger("misc-ros2")

EXIT_OK, EXIT_NO_REPORT, EXIT_BAD_INPUT = 0, 1, 2
DEFAULT_SCALE = 0.01  # metres per map unit for plans not in metres (built-ins, ASCII, geometric)
POLL_S = 0.02
READY_LINE = "misc-ros2: ready"


def ready_key(run: str) -> str:
    from misc_mapstore.protocol.keys import Keys

    return f"{Keys(run).root}/ros2"


def _domain(text: str) -> int:
    try:
        d = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= d <= 232:
        raise argparse.ArgumentTypeError(f"ROS domain id must be 0..232, got {d}")
    return d


def _namespace(text: str) -> str:
    from misc_world.ros2.rmw import RosNameError, check_namespace

    try:
        return check_namespace(text)
    except RosNameError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_ros_args(p: argparse.ArgumentParser) -> None:
    """``--ros-domain``, ``--ros-namespace``, ``--ros-distro``, ``--ros-rate``, ``--ros-map-rate``,
    ``--ros-scale`` (shared with misc-sim, which passes them on)."""
    g = p.add_argument_group("ROS 2 view")
    g.add_argument("--ros-domain", type=_domain, default=0, metavar="N", help="ROS_DOMAIN_ID of the topics (default 0)")
    g.add_argument("--ros-namespace", type=_namespace, default="/misc", metavar="NS",
                   help="namespace of the topics and of the misc_ros2 node (default /misc)")
    g.add_argument("--ros-distro", choices=("jazzy", "humble"), default="jazzy",
                   help="type hashes in the keys: RIHS01 (jazzy, default) or TypeHashNotSupported (humble)")
    g.add_argument("--ros-rate", type=positive_float, default=10.0, metavar="HZ",
                   help="poses and coverage at most this often (default 10)")
    g.add_argument("--ros-map-rate", type=positive_float, default=2.0, metavar="HZ",
                   help="map and paths at most this often (default 2); all of them once more at the end")
    g.add_argument("--ros-scale", type=positive_float, default=None, metavar="M",
                   help=f"metres per map unit (default: 1 for ROS .yaml maps, {DEFAULT_SCALE} otherwise: "
                        "the built-in plans' unit is a centimetre)")


def build_parser() -> argparse.ArgumentParser:
    from misc_mapstore.zenoh_cfg import add_zenoh_args

    p = OneLineParser(
        prog="misc-ros2",
        description="Publish a MISC run as ROS 2 topics on rmw_zenoh key expressions (ros2 topic echo\n"
                    "/misc/map, RViz, Foxglove with RMW_IMPLEMENTATION=rmw_zenoh_cpp) and/or record them\n"
                    "in an MCAP file.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples (README \"ROS 2\"):\n"
               "  misc-ros2 --connect tcp/127.0.0.1:7447 --run demo --map paper\n"
               "  misc-ros2 --connect tcp/127.0.0.1:7447 --run demo --map paper --mcap run.mcap --no-topics\n"
               "exit status: 0 the run's report came (and the recording is written); 1 no report (no router, "
               "--timeout);\n"
               "  2 bad input")
    add_zenoh_args(p, default_mode="client")
    p.add_argument("--run", default="misc", help="run id: keys live under misc/RUN/ (default misc)")
    p.add_argument("--map", required=True, help="the run's map (built-in name or file), for its grid and cell size")
    p.add_argument("--robot-diameter", type=positive_float, default=None, metavar="D", help="the robot body's diameter, as the run's (default 18: cells of 20; 0.18 m for ROS maps)")
    add_ros_args(p)
    p.add_argument("--mcap", metavar="FILE", default=None, help="record the topics in this MCAP file")
    p.add_argument("--no-topics", action="store_true", help="record only (--mcap): publish nothing on Zenoh")
    p.add_argument("--linger", type=nonneg_float, default=10.0, metavar="S",
                   help="seconds to stay after the run's report, the last map answerable (default 10)")
    p.add_argument("--timeout", type=nonneg_float, default=0.0, metavar="S",
                   help="stop after this many seconds whatever happens (default 0: no limit)")
    p.add_argument("--log-level", type=log_level, default="INFO", metavar="LEVEL",
                   help="DEBUG, INFO (default), WARNING or ERROR")
    return p


def geometry_of(plan, scale: float | None):
    from misc_world.ros2.msgs import Geometry

    src = str(getattr(plan, "source", "") or "")
    if scale is None:
        scale = 1.0 if src.lower().endswith((".yaml", ".yml")) else DEFAULT_SCALE
    return Geometry(plan.rows, plan.cols, float(plan.cell_size) * scale)


class Ros2Node:
    """The process: Zenoh in, the view, Zenoh out and/or the recorder (module docstring)."""

    def __init__(self, session, run: str, plan, *, ros, geo, topics, publish: bool, mcap: str | None,
                 rate: float, map_rate: float, domain: int) -> None:
        from misc_mapstore.protocol.keys import Keys
        from misc_mapstore.replica import MapClient
        from misc_world.ros2.publish import RmwZenohPublisher
        from misc_world.ros2.record import McapRecorder
        from misc_world.ros2.view import RunView

        self.session = session
        self.keys = Keys(run)
        self.plan = plan
        self.view = RunView(ros, geo, topics, rate=rate, map_rate=map_rate, every_tick=mcap is not None)
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.report: dict | None = None
        self.report_seen: dict | None = None  # a report put on misc/R/report, not yet confirmed
        self.finished_seen = False
        self.world_seen = False
        self.world_gone = False
        self.recorder = McapRecorder(mcap, ros, topics) if mcap else None
        self.publisher = RmwZenohPublisher(session, ros, topics, domain) if publish else None
        self.map = MapClient(session, self.keys, plan.rows, plan.cols, writer=None, ordered=False)
        self._subs = [
            session.declare_subscriber(self.keys.all_robots("obs"), lambda s: self.inbox.put(("obs", s))),
            session.declare_subscriber(self.keys.progress, lambda s: self.inbox.put(("progress", s))),
            session.declare_subscriber(self.keys.report, lambda s: self.inbox.put(("report", s))),
            session.liveliness().declare_subscriber(self.keys.world_token, self._on_world, history=True),
        ]
        self.rejected = 0
        self.catch_up()
        self._ready = session.liveliness().declare_token(ready_key(run))

    def catch_up(self, timeout: float = 1.0) -> None:
        """The run's tick so far, from the world's progress queryable, before the first frame: a view that
        joins a run under way stamps its first map (the store's, synced at once) with that tick (before, it
        was stamped tick 0, the run's start, in the recording and on the topic).  No world yet (the view
        starts before the run): nothing to learn, the run's clock starts at 0."""
        from misc_mapstore.protocol import codec as wire
        from misc_mapstore.protocol import jsonview
        from misc_mapstore.protocol.messages import Progress

        with contextlib.suppress(Exception):  # an answer that is not a progress is the subscriber's to count
            for r in self.session.get(self.keys.progress, timeout=timeout):
                if r.ok is not None:
                    with contextlib.suppress(wire.WireError):
                        p = jsonview.decode_payload(r.ok.payload.to_bytes(), Progress, str(r.ok.encoding))
                        self.view.progress(p.tick, p.covered, p.coverable, p.total_moves)

    def _on_world(self, sample) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            self.world_seen, self.world_gone = True, False
        else:
            self.world_gone = True

    # -- input ----------------------------------------------------------------------------------

    def drain(self) -> None:
        from misc_mapstore.protocol import codec as wire
        from misc_mapstore.protocol import jsonview
        from misc_mapstore.protocol.messages import Observation, Progress
        from misc_world.core.metrics import report_of

        while True:
            try:
                kind, s = self.inbox.get_nowait()
            except queue.Empty:
                return
            try:
                data = s.payload.to_bytes()
                if kind == "obs":
                    o = wire.decode(data, Observation, rows=self.plan.rows, cols=self.plan.cols)
                    if self.keys.robot_of(str(s.key_expr)) != o.robot:
                        raise wire.WireError("robot id does not match the key")
                    self.view.observe(o.robot, o.tick, o.cell, o.heading)
                elif kind == "progress":
                    p = jsonview.decode_payload(data, Progress, str(s.encoding))  # JSON on the wire
                    self.view.progress(p.tick, p.covered, p.coverable, p.total_moves)
                    self.finished_seen |= p.finished
                elif kind == "report":
                    rep = report_of(data)
                    if rep is None:
                        raise wire.WireError("not a misc-report/1")
                    self.report_seen = rep  # the world's, or anyone's put: confirm_report() tells
            except wire.WireError:
                self.rejected += 1

    def confirm_report(self, timeout: float = 1.0) -> dict | None:
        """The run's report once one was put on ``misc/R/report`` and the world's queryable answers it as
        final (or, its liveliness token gone, cannot answer).  A report put by anyone else while the world runs
        (``z_put -k misc/R/report -p '{"schema": "misc-report/1"}'``) is dropped and counted rejected:
        before, it ended the view, its recording cut short, while the run went on."""
        seen, self.report_seen = self.report_seen, None
        if seen is None or self.report is not None:
            return self.report
        from misc_world.core.metrics import is_final
        from misc_world.launch.ctl import ask_reports

        answers = ask_reports(self.session, self.keys, timeout)
        finals = list(filter(is_final, answers))
        if finals:
            self.report = finals[0]
        elif answers:
            self.rejected += 1
        elif self.world_gone:
            self.report = seen
        else:  # no answer from a world still up (loaded): asked again at the next step
            self.report_seen = seen
        return self.report

    def fetch_report(self, timeout: float) -> dict | None:
        if self.report is None:
            from misc_world.launch.ctl import ask_reports

            self.report = next(iter(ask_reports(self.session, self.keys, timeout)), None)
        return self.report

    # -- output ---------------------------------------------------------------------------------

    def _emit(self, outs, *, record_poses: bool) -> None:
        from misc_world.ros2.msgs import POSE

        for o in outs:
            if self.publisher is not None:
                self.publisher.write(o.topic, o.ros_type, o.data)
            if self.recorder is not None and (record_poses or o.ros_type != POSE):
                self.recorder.write(o)

    def step(self, now: float) -> None:
        self.drain()
        grid = self.map.grid.array
        outs = self.view.frame(now, grid, tuple(sorted(self.map.versions.items())))
        # with a recording, the poses of every tick go in at the end; the throttled ones only to Zenoh
        self._emit(outs, record_poses=self.recorder is None)

    def finish(self) -> None:
        """The final frame: the store's map (synced), the report's paths and figures."""
        self.drain()
        with contextlib.suppress(Exception):
            self.map.sync(timeout=3.0)
        if self.recorder is not None:
            for o in self.view.take_tick_poses():
                self.recorder.write(o)
        self._emit(self.view.finish(self.map.grid.array.copy(), self.report), record_poses=True)
        if self.recorder is not None:
            path = self.recorder.close()
            log.info("recorded %d messages in %s", self.recorder.count, path)

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        with contextlib.suppress(Exception):
            self._ready.undeclare()
        with contextlib.suppress(Exception):
            self.map.close()
        if self.publisher is not None:
            self.publisher.close()
        if self.recorder is not None and not self.recorder.closed:
            with contextlib.suppress(Exception):
                self.recorder.close()


def _cpu() -> float:
    import resource

    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


ROUTER_WAIT_S = 20.0  # how long misc-ros2 tries to reach the router (less with a shorter --timeout)
WORLD_GONE_S = 10.0  # the world's token gone this long with the router link up: the run is over (an agent's)
ROUTER_GONE_S = 120.0  # the router link down this long, the world's token gone: ended (the world's --link-timeout)


def _linked(session) -> bool:
    """Our session has a router (or peer) link now (``zenoh_cfg.linked``); True when Zenoh cannot say."""
    from misc_mapstore.zenoh_cfg import linked

    try:
        return linked(session)
    except Exception:  # noqa: BLE001
        return True


def _open_session(args):
    from misc_mapstore.zenoh_cfg import config_from_args, open_retry, waiting_for_router

    wait = min(ROUTER_WAIT_S, args.timeout) if args.timeout > 0 else ROUTER_WAIT_S  # before: 20 s whatever --timeout
    option = "--timeout" if 0 < args.timeout < ROUTER_WAIT_S else "a shorter --timeout shortens it"
    return open_retry(config_from_args(args, "client"), wait,
                      waiting=waiting_for_router("misc-ros2", list(args.connect), wait, option))


def run(args: argparse.Namespace) -> int:
    from misc_mapstore.protocol.keys import RUN_ID_RULE, valid_run_id
    from misc_world.floorplan import MapError, load
    from misc_world.ros2.msgs import Ros
    from misc_world.ros2.view import Topics

    if args.no_topics and not args.mcap:
        print("misc-ros2: --no-topics needs --mcap FILE (else there is nothing to do)", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not args.connect and not args.listen:
        print("misc-ros2: give the run's router with --connect ENDPOINT", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not valid_run_id(args.run):
        print(f"misc-ros2: bad run id {args.run!r}: {RUN_ID_RULE}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        plan = load(args.map, args.robot_diameter)
    except MapError as e:
        print(f"misc-ros2: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    ros = Ros(args.ros_distro)
    topics = Topics(args.ros_namespace)
    stop = threading.Event()
    old = stop_on_signals(stop)
    try:
        session = _open_session(args)
    except Exception as e:  # noqa: BLE001
        print(f"misc-ros2: cannot reach zenoh at {', '.join(args.connect) or '(peers)'}: {e}", file=sys.stderr)
        return EXIT_NO_REPORT
    node = None
    try:
        try:
            node = Ros2Node(session, args.run, plan, ros=ros, geo=geometry_of(plan, args.ros_scale), topics=topics,
                            publish=not args.no_topics, mcap=args.mcap, rate=args.ros_rate,
                            map_rate=args.ros_map_rate, domain=args.ros_domain)
        except (OSError, ValueError) as e:
            print(f"misc-ros2: {e}", file=sys.stderr)
            return EXIT_BAD_INPUT
        log.info("ROS 2 view of run %s: namespace %s, domain %d, %s%s", args.run, topics.namespace,
                 args.ros_domain, args.ros_distro, f", recording {args.mcap}" if args.mcap else "")
        print(READY_LINE, flush=True)  # stdout: misc-world waits for this line (launch.start_beside_world)
        cpu_ready = _cpu()
        t_end = time.monotonic() + args.timeout if args.timeout else None
        finished_at = gone_at = unlinked_at = None
        while not stop.is_set():
            now = time.monotonic()
            node.step(now)
            if node.confirm_report() is not None:
                break
            if node.finished_seen and finished_at is None:
                finished_at = now
            if finished_at is not None and now - finished_at > 1.0 and node.fetch_report(1.0) is not None:
                break
            if node.world_seen and node.world_gone:
                # the world's token also goes with our router link (a store, the run's router, killed and
                # started again: misc-sim does it): judged only with the link up, WORLD_GONE_S after it
                # went, as an agent judges it; before, misc-ros2 ended there, status 1, its recording cut
                # at the restart while the run went on
                if not _linked(session):
                    unlinked_at = now if unlinked_at is None else unlinked_at
                    gone_at = now
                    if now - unlinked_at > ROUTER_GONE_S:
                        log.warning("the router link has been down for %.0f s: ending without the report",
                                    ROUTER_GONE_S)
                        break
                else:
                    unlinked_at = None
                    gone_at = now if gone_at is None else gone_at
                    if now - gone_at > WORLD_GONE_S:
                        if node.fetch_report(1.0) is None:
                            log.warning("the world's liveliness token has been gone for %.0f s and no report "
                                        "came: ending without it (status 1; the world killed?)", WORLD_GONE_S)
                        break
            else:
                gone_at = unlinked_at = None
            if t_end is not None and now > t_end:
                break
            time.sleep(POLL_S)
        cpu_run = _cpu()
        node.finish()
        log.info("run over: %d messages published, %d rejected inputs; CPU %.2f s to get ready, %.2f s while "
                 "the run went on, %.2f s for the final frame", node.publisher.published if node.publisher else 0,
                 node.rejected, cpu_ready, cpu_run - cpu_ready, _cpu() - cpu_run)
        end = time.monotonic() + args.linger
        while not stop.is_set() and time.monotonic() < end:
            stop.wait(min(0.1, max(0.0, end - time.monotonic())))
        return EXIT_OK if node.report is not None else EXIT_NO_REPORT
    finally:
        if node is not None:
            node.close()
        session.close()
        for s, h in old.items():
            signal.signal(s, h)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format="%(asctime)s misc-ros2 %(levelname)s %(message)s")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
