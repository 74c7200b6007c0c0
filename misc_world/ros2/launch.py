"""Hooks for the launchers: misc-sim ``--ros2`` / ``--mcap FILE`` and misc-world ``--mcap FILE`` start
``misc-ros2`` as a child process beside the run (so the world's hot path is untouched) and wait for it
at the end, bounded."""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time

ROS_OPTS = ("ros_domain", "ros_namespace", "ros_distro", "ros_rate", "ros_map_rate", "ros_scale")
READY_S = 30.0
DONE_S = 60.0


def add_launch_args(p: argparse.ArgumentParser, *, ros2: bool = True) -> None:
    """``--mcap FILE`` (and ``--ros2`` when ``ros2``) plus the ``--ros-*`` options of misc-ros2."""
    from misc_world.ros2.node import add_ros_args

    if ros2:
        p.add_argument("--ros2", action="store_true",
                       help="publish the run as ROS 2 topics on rmw_zenoh keys (a misc-ros2 process; see README)")
    p.add_argument("--mcap", metavar="FILE", default=None,
                   help="record the ROS 2 topics of the run in this MCAP file (a misc-ros2 process)")
    add_ros_args(p)


def wanted(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "ros2", False) or getattr(args, "mcap", None))


def child_cmd(args: argparse.Namespace, connect: list[str], run: str, *, linger: float = 0.0) -> list[str]:
    """The ``misc-ros2`` command line for this run (in this interpreter)."""
    a = [*sum((["--connect", e] for e in connect), []), "--run", run, "--map", str(args.map),
         "--linger", str(linger)]
    if getattr(args, "robot_diameter", None) is not None:
        a += ["--robot-diameter", str(args.robot_diameter)]
    for name in ROS_OPTS:
        v = getattr(args, name, None)
        if v is not None:
            a += ["--" + name.replace("_", "-"), str(v)]
    if getattr(args, "mcap", None):
        a += ["--mcap", str(args.mcap)]
        if not getattr(args, "ros2", False):
            a.append("--no-topics")
    code = "import sys; from misc_world.ros2.node import main as _m; sys.exit(_m())"
    return [sys.executable, "-c", code, *a]


def failure(rc: int | None, args: argparse.Namespace) -> str | None:
    """Why the ROS 2 view the user asked for failed (None: it did not): the launchers then exit 1."""
    import os

    if rc is None:
        return "misc-ros2 did not end after the run"
    if rc != 0:
        return f"misc-ros2 exited {rc}"
    mcap = getattr(args, "mcap", None)
    if mcap and not os.path.isfile(mcap):
        return f"misc-ros2 wrote no {mcap}"
    return None


def wait_ready(session, run: str, timeout: float = READY_S) -> bool:
    """Until misc-ros2's liveliness token ``misc/<run>/ros2`` is there (its subscriptions are up)."""
    from misc_world.ros2.node import ready_key

    end = time.monotonic() + timeout
    key = ready_key(run)
    while time.monotonic() < end:
        try:
            if any(r.ok is not None for r in session.liveliness().get(key, timeout=1.0)):
                return True
        except Exception:  # noqa: BLE001
            pass
        time.sleep(0.05)
    return False


def wait_done(proc: subprocess.Popen | None, timeout: float = DONE_S) -> int | None:
    """misc-ros2 ends by itself after the report (final frame, the MCAP file closed): wait, bounded."""
    if proc is None:
        return None
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        return None


def start_beside_world(args: argparse.Namespace, ready_timeout: float = READY_S) -> subprocess.Popen:
    """misc-world ``--mcap FILE``: a ``misc-ros2 --no-topics --mcap FILE`` child on the world's own
    endpoints (``--connect``, else a ``--listen`` with a fixed port); its output goes to stderr.  With
    ``--connect`` (the router is up) it returns once the child says it listens (bounded), so the
    recording holds the run from its first tick; a world that is the router itself cannot wait (the
    child connects once the world's session is open: its first ticks may be missing, the final map
    and paths are not)."""
    from misc_world.ros2.node import READY_LINE

    connect = list(getattr(args, "connect", None) or [])
    eps = connect or [e for e in (getattr(args, "listen", None) or []) if not e.rstrip("/").endswith(":0")]
    if not eps:
        raise ValueError("--mcap needs --connect ENDPOINT or a --listen endpoint with a fixed port")
    cmd = child_cmd(args, eps, getattr(args, "run", "misc"))
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=sys.stderr,
                            start_new_session=True, text=True)
    ready = threading.Event()

    def pump() -> None:  # forward the child's stdout to our stderr, noting its ready line
        for line in proc.stdout:
            if line.strip() == READY_LINE:
                ready.set()
            else:
                sys.stderr.write(line)
        ready.set()  # it ended

    threading.Thread(target=pump, name="misc-ros2-stdout", daemon=True).start()
    if connect and not ready.wait(ready_timeout):
        sys.stderr.write(f"misc-world: misc-ros2 not ready after {ready_timeout:.0f}s; the run starts anyway\n")
    return proc


def stop_child(proc: subprocess.Popen, timeout: float = DONE_S) -> int | None:
    """Wait for misc-ros2 to end after the report (bounded), else SIGTERM it, then SIGKILL (by pid)."""
    import contextlib
    import os
    import signal

    rc = wait_done(proc, timeout)
    if rc is not None:
        return rc
    for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            return proc.wait(timeout=wait)
    return None
