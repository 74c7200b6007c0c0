"""misc-sim: a whole MISC system on this machine.

Default (physics engine over Zenoh): picks a free port on 127.0.0.1 (or ``--listen``), starts
``misc-mapstore`` (its embedded Zenoh router listens there), ``misc-world run`` and one ``misc-agent``
process per robot, all connecting to that router as clients (``--direct-links``: the world also listens
on a 127.0.0.1 port of its own and every agent also connects there, world and agents Zenoh peers, so a
tick's observations, Tick and actions go world <-> agent directly while the store still takes the Tick
and the actions from its router; a robot started by hand with only ``--connect ROUTER`` joins either
way); waits for the report (bounded by ``--timeout``),
prints the summary, writes ``--report``, stops every process it started (by pid: SIGTERM, SIGKILL after
a grace) and exits 0 only on complete coverage (1 incomplete or failed, 2 bad input).

``--kill ID@TICK`` and ``--add ID@TICK[=ROW,COL]`` (repeatable) are scheduled in the world first
(ctl ``kill``/``add`` with ``?at=TICK``): the robot fails exactly before tick TICK is planned, as in the
in-process engine, and a lockstep clock stops at TICK until the added robot has joined (at most
30 s, its cell chosen by the world then unless given), so both engines give the same run.  When the
clock gets there, misc-sim SIGKILLs the agent's process / starts the new agent process.  ``--engine grid`` runs the
exact in-process engine instead (``misc_world.launch.inprocess``); ``--world-engine grid`` keeps the processes
but puts the exact grid engine inside the world process.

Rerun (``misc_mapstore.viz.stream``): every process logs into one recording (application ``misc``, the run id
as recording id).  ``--viewer`` / ``--serve-viewer PORT`` spawn the native viewer / serve the web viewer
once, here, and every child gets ``--connect-viewer`` to it (``--connect-viewer URL``: to the user's
viewer); ``--rrd FILE`` with ``{process}`` in FILE gives every child its own file (``run-world.rrd``,
``run-store.rrd``, ``run-agent-1.rrd`` ...), a FILE without it is written by the world alone.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from misc_mapstore.cli_args import readers_may_go
from misc_mapstore.lifeline import child_env, stop_on_signals
from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.keys import Keys, valid_run_id
from misc_world.core.metrics import is_final, pace_line, progress_text, report_of
from misc_world.core.spec import RunSpec, SpecError, run_spec
from misc_world.core.world import TICK_SECONDS
from misc_world.launch.sim_args import parse_args
from misc_world.ros2 import launch as ros2_launch

GRACE_S = 5.0
ADD_HOLD_S = 30.0  # an added robot: the lockstep clock waits this long at most for its process to join
STORE_RESTARTS = 3  # a store that dies during the run is started again this many times at most


def module_cmd(module: str, *args) -> list[str]:
    """Run ``module.main()`` with ``args`` as argv in this interpreter (no console script needed)."""
    code = f"import sys; from {module} import main as _m; sys.exit(_m())"
    return [sys.executable, "-c", code, *map(str, args)]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_of(endpoint: str) -> tuple[str, int] | None:
    try:
        proto, rest = endpoint.split("/", 1)
        host, port = rest.rsplit(":", 1)
        return host.strip("[]"), int(port.split("#", 1)[0])
    except ValueError:
        return None


def _listen_error(endpoint: str) -> str | None:
    """Why misc-sim cannot give ``endpoint`` to its store, or None: misc-sim waits for the store on that
    TCP port and every child connects there, so it is ``tcp/HOST:PORT`` (before, a udp endpoint or port
    99999 failed after the processes had started, status 1)."""
    hp = _port_of(endpoint)
    if not endpoint.startswith("tcp/") or hp is None or not hp[0]:
        return "give a TCP endpoint tcp/HOST:PORT, e.g. tcp/127.0.0.1:7447"
    if not 0 <= hp[1] <= 65535:
        return f"port {hp[1]} is not a TCP port (0-65535)"
    return None


def wait_port(host: str, port: int, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


class Processes:
    """The processes this run started, stopped by pid."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        with open(self.log_dir / f"{name}.log", "ab") as log:
            env = child_env(dict(os.environ, PYTHONUNBUFFERED="1"))  # ends with us (misc_mapstore.lifeline)
            p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env=env, start_new_session=True)
        self.procs[name] = p
        return p

    def last_line(self, name: str) -> str:
        """The last non-empty line of a child's output (its own one-line reason, if it gave one)."""
        try:
            lines = [ln.strip() for ln in (self.log_dir / f"{name}.log").read_text(errors="replace").splitlines()]
        except OSError:
            return "(no output)"
        lines = [ln for ln in lines if ln]
        return lines[-1] if lines else "(no output)"

    def wait_line(self, name: str, text: str, timeout: float, seen: int = 0) -> str | None:
        """Wait until child ``name`` prints ``text`` (None) or exits first (why, one line), bounded.
        ``seen``: how many times the log (appended to by every start of ``name``) already holds it."""
        p = self.procs[name]
        path = self.log_dir / f"{name}.log"
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.count_line(name, text) > seen:
                return None
            if p.poll() is not None:
                return f"exited ({p.returncode}) at start-up: {self.last_line(name)}"
            time.sleep(0.05)
        return f"did not start within {timeout:.0f} s (log {path})"

    def count_line(self, name: str, text: str) -> int:
        try:
            return (self.log_dir / f"{name}.log").read_text(errors="replace").count(text)
        except OSError:
            return 0

    def died_at_startup(self, killed: set[str], started: bool = False) -> str | None:
        """A robot process that ended with an error before it had a body, or, while the run has not
        ``started``, with its body before its first plan (the world holds such a robot out of --robots K
        until its agent is back: misc-sim, which starts none again, would wait until --timeout), as one
        line; else None."""
        for name in self.procs:
            if name.startswith("agent-") and name not in killed and self.ended_without_body(name):
                p = self.procs[name]
                return f"robot {name[6:]}'s misc-agent exited ({p.returncode}) at start-up: {self.last_line(name)}"
            if not started and name.startswith("agent-") and name not in killed \
                    and self.ended_before_first_plan(name):
                p = self.procs[name]
                return (f"robot {name[6:]}'s misc-agent exited ({p.returncode}) with its body, before its first "
                        f"plan: {self.last_line(name)}")
        return None

    def _failed_log(self, name: str) -> str | None:
        """The log of child ``name`` if it ended with an error ("" when unreadable), else None."""
        p = self.procs.get(name)
        if p is None or p.poll() is None or p.returncode == 0:
            return None
        try:
            return (self.log_dir / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""

    def ended_before_first_plan(self, name: str) -> bool:
        """Child ``name`` (an agent) ended with an error after its body, before its first observation."""
        text = self._failed_log(name)
        return text is not None and "has a body" in text and "first plan at tick" not in text

    def ended_without_body(self, name: str) -> bool:
        """Child ``name`` (an agent) ended with an error before the world gave it a body."""
        text = self._failed_log(name)
        return text is not None and "has a body" not in text

    def kill(self, name: str, sig: int = signal.SIGKILL) -> bool:
        p = self.procs.get(name)
        if p is None or p.poll() is not None:
            return False
        try:
            os.kill(p.pid, sig)
        except ProcessLookupError:
            return False
        return True

    def stop(self, names: list[str], grace: float = GRACE_S) -> None:
        live = [(n, self.procs[n]) for n in names if n in self.procs and self.procs[n].poll() is None]
        for _, p in live:
            for sig in (signal.SIGCONT, signal.SIGTERM):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, sig)
        end = time.monotonic() + grace
        for _, p in live:
            try:
                p.wait(timeout=max(0.05, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGKILL)
                p.wait(timeout=5)

    def stop_all(self, world_first: bool = False) -> None:
        """Stop every child: the agents, then the world, then the rest (the store last).  ``world_first``
        (a run stopped before it was over): the world before the agents, so that its report keeps the robots
        as they were; the agents stopped first, the world saw every token go and failed every robot at
        the last tick (QA session 14)."""
        agents = [n for n in self.procs if n.startswith("agent-")]
        if world_first:
            self.stop(["world"])
        self.stop(agents)
        self.stop(["world"])
        self.stop([n for n in self.procs if n not in agents and n != "world"])


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    with readers_may_go():  # misc-sim ... | head: the run goes on, its report and figure are written
        return _main(args)


def _main(args) -> int:
    if args.engine != "grid" and (err := _too_large(args.map, args.robot_diameter)) is not None:
        print(f"misc-sim: {err}", file=sys.stderr)  # at once, not after computing the plan's ground truth
        return 2
    try:
        spec = run_spec(args.map, args.robots, robot_diameter=args.robot_diameter, starts=args.start,
                        kills=args.kill_events, adds=args.add_events)
    except SpecError as e:
        print(f"misc-sim: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C while a large plan's ground truth is computed: one line, no traceback
        print(f"misc-sim: interrupted while loading {args.map}", file=sys.stderr)
        return 1
    for note in (*spec.plan.notes, *spec.notes):
        print(f"misc-sim: note: {args.map}: {note}", file=sys.stderr)
    if args.engine == "grid":
        from misc_world.launch.inprocess import run_from_args

        if ros2_launch.wanted(args):
            print("misc-sim: --ros2 and --mcap need the distributed run (not --engine grid)", file=sys.stderr)
            return 2
        return run_from_args(args, spec)
    return run_distributed(args, spec)


def _too_large(map_name: str, robot_diameter: float | None) -> str | None:
    """Why the distributed run refuses this geometric plan's grid, known before it is built."""
    from misc_world.floorplan import grid_shape_of

    shape = grid_shape_of(map_name, robot_diameter)
    return None if shape is None else wire.grid_size_error(*shape)


def run_distributed(args, spec: RunSpec) -> int:
    plan = spec.plan
    if (err := wire.grid_size_error(plan.rows, plan.cols)) is not None:
        print(f"misc-sim: {err}", file=sys.stderr)  # the grid engine (--engine grid) takes any size
        return 2
    run = args.run or f"sim-{os.getpid()}"
    if not valid_run_id(run):
        print(f"misc-sim: bad run id {run!r}", file=sys.stderr)
        return 2
    if args.data_dir and Path(args.data_dir).exists() and not Path(args.data_dir).is_dir():
        # before: the store exited 2 at start-up and misc-sim 1, after the other processes had started
        print(f"misc-sim: --data-dir {args.data_dir} is a file, not a directory", file=sys.stderr)
        return 2
    if args.listen is not None and (why := _listen_error(args.listen)) is not None:
        print(f"misc-sim: --listen {args.listen}: {why}", file=sys.stderr)
        return 2
    if args.data_dir and (held := _stored_files(Path(args.data_dir))):
        # the store would start from that map: robots would find it covered and stop (0 moves, incomplete)
        print(f"misc-sim: --data-dir {args.data_dir} holds a store's map already ({', '.join(held)}, an earlier "
              "run's): give an empty or new directory", file=sys.stderr)
        return 2
    if args.report:  # an earlier run's report must never stand for this one, which may end without one
        try:
            Path(args.report).unlink(missing_ok=True)
        except OSError as e:
            print(f"misc-sim: cannot replace --report {args.report}: {e.strerror}", file=sys.stderr)
            return 2
    endpoint = args.listen or f"tcp/127.0.0.1:{free_port()}"
    hp = _port_of(endpoint)
    own_logs = args.log_dir is None
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="misc-sim-"))
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
        probe = log_dir / f".misc-sim-{os.getpid()}"
        probe.touch()
        probe.unlink()
    except OSError as e:  # a FileNotFoundError traceback (status 1) before, or a failure at the first child
        print(f"misc-sim: cannot write --log-dir {log_dir}: {e.strerror or e}", file=sys.stderr)
        return 2
    procs = Processes(log_dir)
    stop = threading.Event()
    old = stop_on_signals(stop)
    session = None
    report = None
    failed_child = False
    timed_out = False
    ros2_rc = None
    final_grid = None
    viz = None
    try:
        viz, viewer_url = _viewer(args, run)  # the viewer spawned / served once; every child connects

        def viewer_opts(process: str) -> list[str]:
            return _child_viewer_opts(args, process, viewer_url, run)

        # the grid as this process loaded it: the store need not compute the plan's ground truth again
        # before it is ready (a second or so of a geometric plan's start-up)
        plan = spec.plan
        store_cmd = ["--listen", endpoint, "--run", run, "--rows", plan.rows, "--cols", plan.cols,
                     "--cell-size", repr(float(plan.cell_size)), *viewer_opts("store")]
        # the store always persists (without --data-dir, to a fresh directory beside the logs): a store
        # that dies during the run is started again on the same endpoint and gets every delta back
        store_cmd += ["--data-dir", args.data_dir or tempfile.mkdtemp(prefix="store-data-", dir=log_dir)]
        if ros2_launch.wanted(args):  # misc-ros2 beside the run (it connects once the store listens);
            procs.start("ros2", ros2_launch.child_cmd(args, [endpoint], run))  # the robots wait for it
        procs.start("mapstore", module_cmd("misc_world.launch.mapstore", *store_cmd))
        # our own store must be up: another router (or any listener) on the port must not stand in for it
        why = procs.wait_line("mapstore", "misc-mapstore: ready", 60.0)
        if why is not None:
            print(f"misc-sim: misc-mapstore {why}", file=sys.stderr)
            return 1
        if hp is not None and not wait_port(hp[0], hp[1], 30.0):
            print(f"misc-sim: the store did not listen on {endpoint} (log {log_dir / 'mapstore.log'})",
                  file=sys.stderr)
            return 1
        if not args.quiet:  # where to reach the run from another terminal (misc-ctl, misc-ros2, a viewer)
            print(f"misc-sim: run {run}, store and router at {endpoint} (misc-ctl --connect {endpoint} --run {run} "
                  f"status | kill ID | add ID | watch); logs in {log_dir}", flush=True)
        session = _client_session(endpoint)
        watcher = Watcher(session, Keys(run), plan.rows, plan.cols,
                          follow_clock=bool(spec.kills or spec.adds))
        world_report = log_dir / "world-report.json"  # read back when the run is interrupted
        world_report.unlink(missing_ok=True)  # a --log-dir used before: never an earlier run's report
        # --direct-links: the world a peer listening on a port of its own and linked to the router, every
        # agent a peer linked to both (robots started by hand with only --connect ROUTER are clients)
        world_ep = f"tcp/127.0.0.1:{free_port()}" if args.direct_links else None
        links = ["--mode", "peer", "--listen", world_ep] if world_ep else []
        world_cmd = ["run", "--map", args.map, *links, "--connect", endpoint, "--run", run, "--robots", args.robots,
                     "--clock", args.clock, "--rtf", args.rtf, "--deadline", args.deadline,
                     "--rejoin-grace", args.rejoin_grace,
                     "--seed", args.seed, "--engine", args.world_engine or "physics", "--report", world_report]
        if args.max_ticks is not None:
            world_cmd += ["--max-ticks", args.max_ticks]
        for s in args.start or []:
            world_cmd += ["--start", s]
        world_cmd += viewer_opts("world")
        if args.robot_diameter is not None:
            world_cmd += ["--robot-diameter", args.robot_diameter]
        procs.start("world", module_cmd("misc_world.node.cli", *world_cmd))

        def agent_cmd(rid: str, cell=None) -> list[str]:
            a = [*(["--mode", "peer", "--connect", world_ep] if world_ep else []), "--connect", endpoint, "--run", run, "--robot", rid, "--policy", args.policy,
                 *viewer_opts(f"agent-{rid}")]
            if cell is not None:
                a += ["--start", f"{cell[0]},{cell[1]}"]
            return module_cmd("misc_agent.agent", *a)

        # kills and adds are scheduled in the world (exact ticks, as in the in-process engine); the
        # processes are killed / started when the clock gets there
        if (spec.kills or spec.adds) and not watcher.wait_world(30.0):
            print(f"misc-sim: the world did not come up (log {log_dir / 'world.log'})", file=sys.stderr)
            return 1
        # every event must be scheduled before the first robot starts (else the clock could pass its
        # tick first): retry a lost or slow answer (scheduling twice is harmless), give up with status 1
        events = [("kill", k.robot, None, k.tick, 0.0) for k in spec.kills] + \
                 [("add", a.robot, a.cell, a.tick, ADD_HOLD_S) for a in spec.adds]
        for what, rid, cell, at, hold in events:
            ans = None
            for _ in range(3):
                ans = watcher.ctl(what, rid, cell, at=at, hold=hold)
                if ans is not None:
                    break
            if ans is None or not ans.get("ok"):
                print(f"misc-sim: cannot schedule --{what} {rid}@{at}: {ans or 'no answer from the world'}",
                      file=sys.stderr)
                return 1
        if "ros2" in procs.procs and not ros2_launch.wait_ready(session, run):
            print(f"misc-sim: misc-ros2 did not come up (log {log_dir / 'ros2.log'})", file=sys.stderr)
            return 1
        for rid in spec.starts:
            procs.start(f"agent-{rid}", agent_cmd(rid))
        kills = sorted(spec.kills, key=lambda k: k.tick)
        adds = sorted(spec.adds, key=lambda a: a.tick)
        t_end = time.monotonic() + args.timeout
        last_line = 0.0
        said_tick = 0  # the tick of the last kill or add line printed
        pace_from: tuple[float, int] | None = None  # realtime: (when, tick) of the first progress after the start
        pace_said = args.clock != "realtime"
        store_restarts = 0
        started, asked_started = False, 0.0  # whether the world's run has started (asked for --add ID@0)
        added: set[str] = set()  # agents of --add started, not yet known to have a body or to be refused
        not_added: set[str] = set()
        while not stop.is_set():
            report = watcher.confirmed_report(world_report)
            if report is not None:
                break
            now = time.monotonic()
            if now > t_end:
                # the run still going is said as such: 'no report within' read as if the world had failed
                # to make one (a realtime run at --rtf 1 takes 0.5 s a tick: minutes on a large plan)
                going = f" at tick {watcher.tick}" if watcher.tick > 0 else ""
                print(f"misc-sim: the run was not over{going} after --timeout {args.timeout:.0f}s (a longer run "
                      f"needs a larger --timeout; logs in {log_dir})", file=sys.stderr)
                timed_out = True
                break
            if procs.procs["world"].poll() is not None:
                report = watcher.fetch_report(2.0)
                if report is None:
                    rc = procs.procs["world"].returncode
                    why = "" if rc < 0 else f": {procs.last_line('world')}"  # a signal leaves no reason
                    print(f"misc-sim: {_ended_without_report('world', rc, watcher.tick)}{why} (logs in {log_dir})",
                          file=sys.stderr)
                break
            for name in sorted(n for n in added if procs.ended_without_body(n)):
                # the world refused the body (its cell taken, say): recorded as add-refused, the run goes on
                added.discard(name)
                not_added.add(name)
                print(f"misc-sim: robot {name[6:]} was not added: {procs.last_line(name)}", flush=True)
            # (an added robot's agent that ends without a body is "not added" above, on the next round if it
            # ended just now: never a failed child, or a refusal a moment after that check ended the run)
            dead = procs.died_at_startup(killed={f"agent-{k.robot}" for k in spec.kills if k not in kills}
                                         | not_added | added, started=watcher.tick > 0)
            if dead is not None:
                print(f"misc-sim: {dead}", file=sys.stderr)
                failed_child = True
                break
            tick = watcher.tick
            if procs.procs["mapstore"].poll() is not None:
                why = _restart_store(procs, store_cmd, endpoint, tick, store_restarts)
                store_restarts += 1
                if why is not None:
                    print(f"misc-sim: {why} (log {log_dir / 'mapstore.log'})", file=sys.stderr)
                    failed_child = True
                    break
            # a kill once the clock's Tick says the world failed the robot: progress says tick 0 while the
            # world waits for the robots to join, and a robot killed then never joined (--kill 1@0 hung)
            while kills and watcher.clock >= kills[0].tick:
                k = kills.pop(0)
                ok = procs.kill(f"agent-{k.robot}")
                print(f"misc-sim: tick {k.tick}: SIGKILL robot {k.robot}" + ("" if ok else " (not running)"),
                      flush=True)
                said_tick = max(said_tick, k.tick)
            while adds and tick >= adds[0].tick:
                if adds[0].tick == 0 and not started and spec.starts:
                    # progress says tick 0 while the world waits for the robots to join: a robot added
                    # at tick 0 starts once the run has (else it takes a start robot's place or cell)
                    if now - asked_started < 0.2:
                        break
                    asked_started = now
                    st = watcher.ctl("status", "", None)
                    started = bool(st and st.get("started"))
                    if not started:
                        break
                a = adds.pop(0)
                procs.start(f"agent-{a.robot}", agent_cmd(a.robot, a.cell))
                added.add(f"agent-{a.robot}")
                print(f"misc-sim: tick {tick}: started robot {a.robot}", flush=True)
                said_tick = max(said_tick, tick)
            # the progress is the world's, put every 0.5 s: one from before a kill or add line just printed
            # would show the run going back, the killed robot live (QA session 14); the next one is newer
            if not args.quiet and args.progress_every > 0 and now - last_line > args.progress_every and \
                    watcher.progress is not None and \
                    watcher.progress.coverable and watcher.progress.tick >= said_tick:
                last_line = now
                print(f"misc-sim: {progress_text(watcher.progress, len(spec.starts))}", flush=True)
            if not pace_said and watcher.progress is not None and watcher.progress.tick > 0:
                if pace_from is None:
                    pace_from = (now, watcher.progress.tick)
                elif (line := pace_line("misc-sim", watcher.progress.tick - pace_from[1], now - pace_from[0],
                                        args.rtf, TICK_SECONDS)) is not None:
                    pace_said = True
                    print(line, file=sys.stderr, flush=True)
            watcher.changed.wait(0.05)
            watcher.changed.clear()
    finally:
        if report is not None:  # misc-ros2 writes its final frame (the store's map) and ends by itself
            ros2_rc = ros2_launch.wait_done(procs.procs.get("ros2"))
        if session is not None:
            if report is not None and getattr(args, "figure", None):
                final_grid = _store_grid(session, Keys(run), plan.rows, plan.cols)
            watcher.close()
            session.close()
        procs.stop_all(world_first=report is None)
        for s, h in old.items():
            signal.signal(s, h)
        if viz is not None:
            _hold_viewer(viz, report is not None)  # Ctrl-C works again here
            viz.close()
    if report is None and (stop.is_set() or timed_out) and not failed_child:
        # interrupted (a signal, or --timeout): the world wrote what it had when it was stopped; kept,
        # marked incomplete
        try:
            report = json.loads(world_report.read_text())
        except (OSError, ValueError, NameError):
            report = None
        if report is not None:
            report["interrupted"] = True
            report["complete"] = False
            report["paper_repetition_rate"] = None
            if args.report:
                Path(args.report).parent.mkdir(parents=True, exist_ok=True)
                Path(args.report).write_text(json.dumps(report, indent=1) + "\n")
            if getattr(args, "figure", None):  # from the partial report's paths, as the grid engine draws it
                _write_figure(args.figure, plan, None, report)
        when = f" at tick {report.get('ticks')}" if report is not None and report.get("ticks") is not None else ""
        print(("misc-sim: stopped on --timeout" if timed_out else "misc-sim: interrupted") + when +
              "; every process stopped" +
              (f", partial report (incomplete) in {args.report}" if report is not None and args.report else ""),
              file=sys.stderr, flush=True)
        if report is not None and not args.quiet:  # what was done, as the in-process engine prints it
            from misc_world.launch.inprocess import print_summary

            print_summary(report, plan=plan)
        return 1
    if report is None:
        return 1
    if report.get("stopped_at_max_ticks"):
        from misc_world.core.metrics import max_ticks_line

        print(max_ticks_line("misc-sim", report, int(report.get("max_ticks") or 0), args.max_ticks is None),
              file=sys.stderr)
    if not args.quiet:
        from misc_world.launch.inprocess import print_summary

        print_summary(report, plan=plan)
    if args.report:
        try:
            Path(args.report).parent.mkdir(parents=True, exist_ok=True)
            Path(args.report).write_text(json.dumps(report, indent=1) + "\n")
        except OSError as e:
            print(f"misc-sim: cannot write --report {args.report}: {e.strerror or e}", file=sys.stderr)
            return 1
    if getattr(args, "figure", None):
        _write_figure(args.figure, plan, final_grid, report)
    if ros2_launch.wanted(args) and (why := ros2_launch.failure(ros2_rc, args)):
        print(f"misc-sim: {why} (log {log_dir / 'ros2.log'})", file=sys.stderr)
        return 1
    if report.get("complete"):
        if own_logs:
            shutil.rmtree(log_dir, ignore_errors=True)
        return 0
    print(f"misc-sim: coverage incomplete (logs in {log_dir})", file=sys.stderr)
    return 1


def _ended_without_report(name: str, rc: int, tick: int) -> str:
    """'the world was killed by SIGKILL at tick 7, without a report' (a signal names itself)."""
    how = f"exited ({rc})"
    if rc < 0:
        try:
            how = f"was killed by {signal.Signals(-rc).name}"
        except ValueError:
            how = f"was killed by signal {-rc}"
    when = f" at tick {tick}" if tick >= 0 else ""
    return f"the {name} {how}{when}, without a report"


def _restart_store(procs: Processes, store_cmd: list[str], endpoint: str, tick: int, done: int) -> str | None:
    """The store ended during the run: start it again with the same command (same endpoint, same data
    directory: it replays every acknowledged delta, the agents push back what it lacks) and wait until
    it is ready.  None once it is back; else why the run cannot go on, one line."""
    rc = procs.procs["mapstore"].returncode
    when = f"at tick {tick}" if tick >= 0 else "before the first tick"
    if done >= STORE_RESTARTS:
        return f"the store exited ({rc}) {when}, after {STORE_RESTARTS} restarts already: giving up"
    print(f"misc-sim: the store exited ({rc}) {when}; starting it again on {endpoint} "
          f"({done + 1} of at most {STORE_RESTARTS})", flush=True)
    ready = "misc-mapstore: ready"
    seen = procs.count_line("mapstore", ready)
    procs.start("mapstore", module_cmd("misc_world.launch.mapstore", *store_cmd))
    why = procs.wait_line("mapstore", ready, 60.0, seen=seen)
    if why is not None:
        return f"the store exited ({rc}) {when} and could not be started again: it {why}"
    print("misc-sim: the store is back", flush=True)
    return None


def _store_grid(session, keys: Keys, rows: int, cols: int, timeout: float = 3.0):
    """The store's grid at the end of the run (a snapshot query), or None."""
    from misc_mapstore.protocol import codec as wire
    from misc_mapstore.protocol.messages import SyncReply, SyncRequest

    try:
        for r in session.get(keys.sync, payload=wire.encode(SyncRequest({}, True)), timeout=timeout):
            if r.ok is None:
                continue
            reply = wire.decode(r.ok.payload.to_bytes(), SyncReply, rows=rows, cols=cols)
            if reply.snapshot is not None:
                return reply.snapshot.array().copy()
    except Exception:  # noqa: BLE001 - the figure then uses the report's paths
        return None
    return None


def _write_figure(path: str, plan, grid, report: dict) -> None:
    """The picture of the finished run; from the report's paths when the store's grid is missing."""
    try:
        from misc_world.viz.figure import grid_from_report, render_figure

        if grid is None:
            grid = grid_from_report(plan, report)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        render_figure(path, plan, grid, report)
    except Exception as e:  # a by-product: say so, keep the run's status
        print(f"misc-sim: could not write the figure: {e}", file=sys.stderr)


def _viewer(args, run: str):
    """Rerun: misc-sim spawns the native viewer / serves the web viewer once (``--viewer``,
    ``--serve-viewer``) and every child connects to it.  Returns (the sim's own Viz holding the viewer
    server, or None; the URL the children pass as ``--connect-viewer``, or None)."""
    if not (getattr(args, "viewer", False) or getattr(args, "serve_viewer", None) is not None):
        return None, None
    try:
        from misc_mapstore.viz.stream import Viz
    except ImportError:
        return None, None
    ns = argparse.Namespace(viewer=getattr(args, "viewer", False), serve_viewer=getattr(args, "serve_viewer", None),
                            bind=getattr(args, "bind", None), connect_viewer=None, rrd=None, recording_id=run)
    viz = Viz.from_args(ns, recording_id=run, process="sim")
    return viz, getattr(viz, "connect_url", None)


def _child_viewer_opts(args, process: str, url: str | None, run: str) -> list[str]:
    """The Rerun options of one child (``misc_mapstore.viz.options.child_viewer_argv``): --connect-viewer
    (the viewer above or the user's), --rrd when FILE holds {process} (else the world's only), and
    --recording-id (default the run id)."""
    from misc_mapstore.viz.options import child_viewer_argv

    return child_viewer_argv(args, process, connect_url=url, recording_id=run)


def _hold_viewer(viz, ran: bool) -> None:
    """After a run whose web viewer this misc-sim serves: keep it up until Ctrl-C on a terminal."""
    if not ran or getattr(viz, "server", None) is None:
        return
    import types

    from misc_world.viz.run import hold_viewer

    with contextlib.suppress(KeyboardInterrupt):
        hold_viewer(types.SimpleNamespace(viz=viz))


def _stored_files(data_dir: Path) -> list[str]:
    """The store's files in ``data_dir`` that hold a map (a snapshot, logged deltas)."""
    from misc_mapstore.store.persist import LOG_NAME, SNAPSHOT_NAME

    return [n for n in (SNAPSHOT_NAME, LOG_NAME) if (data_dir / n).is_file() and (data_dir / n).stat().st_size > 8]


def _client_session(endpoint: str):
    from misc_mapstore.zenoh_cfg import open_retry, session_config

    return open_retry(session_config("client", connect=[endpoint]), 20.0)


class Watcher:
    """Follows the run: the clock (for --kill/--add), progress and the report."""

    def __init__(self, session, keys: Keys, rows: int, cols: int, *, follow_clock: bool = True) -> None:
        from misc_mapstore.protocol import codec as wire
        from misc_mapstore.protocol import jsonview
        from misc_mapstore.protocol.messages import Progress, Tick

        self.session = session
        self.keys = keys
        self.tick = -1
        self.clock = -1  # the last Tick's number: the clock itself (progress says tick 0 before the start)
        self.progress = None
        self.report: dict | None = None
        self.report_seen: dict | None = None  # a final report put on misc/R/report, not yet confirmed
        self.last_seen: dict | None = None  # one the world did not answer about: used once the world is gone
        self.ignored_reports = 0
        self.changed = threading.Event()

        def on_tick(s):
            try:
                t = wire.decode(s.payload.to_bytes(), Tick, rows=rows, cols=cols)
            except wire.WireError:
                return
            self.tick = max(self.tick, t.tick)
            self.clock = max(self.clock, t.tick)
            self.changed.set()

        def on_progress(s):
            try:
                self.progress = jsonview.decode_payload(s.payload.to_bytes(), Progress, str(s.encoding))
            except wire.WireError:
                return
            self.tick = max(self.tick, self.progress.tick)

        def on_report(s):
            rep = report_of(s.payload.to_bytes(), final_only=True)
            if rep is not None:
                self.report_seen = rep  # the world's, or anyone's put: confirmed_report() tells
                self.changed.set()

        # the clock itself only when processes must be killed or started at a tick (decoding every
        # Tick costs this process as much CPU as a robot's planner); progress carries the tick too
        self._subs = [
            session.declare_subscriber(keys.progress, on_progress),
            session.declare_subscriber(keys.report, on_report),
        ]
        if follow_clock:
            self._subs.append(session.declare_subscriber(keys.tick, on_tick))

    def ctl(self, command: str, robot: str, cell, *, at: int | None = None, hold: float = 0.0) -> dict | None:
        from misc_mapstore.protocol.messages import Control
        from misc_world.launch.ctl import ask

        try:
            return ask(self.session, self.keys, Control(command, robot, cell), 5.0, hold=hold, at=at)
        except Exception:  # noqa: BLE001
            return None

    def wait_world(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                if any(r.ok is not None for r in self.session.liveliness().get(self.keys.world_token, timeout=1.0)):
                    return True
            except Exception:  # noqa: BLE001
                pass
            time.sleep(0.1)
        return False

    def confirmed_report(self, world_report: Path, timeout: float = 2.0) -> dict | None:
        """The run's report once one was put on ``misc/R/report`` and it is the world's: the world writes
        its ``--report`` file (``world_report``) before it puts it, and answers it, final, on its
        queryable.  A report put by anyone else while the world runs (``z_put -k misc/R/report -p
        '{"schema": "misc-report/1"}'``) is ignored (before, it ended the run: every process stopped,
        then a KeyError traceback in the summary)."""
        seen, self.report_seen = self.report_seen, None
        if seen is None or self.report is not None:
            return self.report
        try:
            rep = report_of(world_report.read_bytes(), final_only=True)
        except OSError:
            rep = None
        if rep is None:
            from misc_world.launch.ctl import ask_reports

            answers = ask_reports(self.session, self.keys, timeout)
            # the world's final report; no answer (a loaded world, or one gone): not taken on silence,
            # the world's exit is followed by fetch_report, which falls back to the last one put
            rep = next(filter(is_final, answers), None)
            if not answers:
                self.last_seen = seen
                return None
        if rep is None:
            self.ignored_reports += 1
            if self.ignored_reports == 1:
                print(f"misc-sim: ignored a report put on {self.keys.report} while the world runs (not the "
                      "world's)", file=sys.stderr, flush=True)
        self.report = rep
        return rep

    def fetch_report(self, timeout: float) -> dict | None:
        if self.report is not None:
            return self.report
        from misc_world.launch.ctl import ask_reports

        self.report = next(iter(ask_reports(self.session, self.keys, timeout, final_only=True)), None)
        if self.report is None and self.last_seen is not None:  # the world is gone: the last report it put
            self.report = self.last_seen
        return self.report

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        self._subs = []


if __name__ == "__main__":
    sys.exit(main())
