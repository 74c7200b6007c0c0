"""misc-ctl: talk to a running MISC system.

``misc-ctl --connect ENDPOINT [--run R] status | kill ID | add ID [--at ROW,COL] | watch [KEYEXPR]``

- ``status``: the world's tick, live and failed robots, coverage, rejected-message counter (JSON).
- ``kill ID``: the world fails robot ID at once, as a crash would (its body stays; its agent process,
  wherever it runs, sees itself failed in the next tick and exits with status 4).
- ``add ID [--at ROW,COL]``: asks the world whether the id and cell are acceptable (without ``--at``
  the world proposes a free cell and reserves it), then starts a ``misc-agent`` process here,
  detached (own session, output to ``--agent-log``, default ``misc-agent-ID.log``), connecting to the
  same endpoint; it prints the agent's pid.  The robot joins when that agent asks for its body;
  with ``--hold S`` a lockstep world stops its clock until then (at most S seconds), so the robot
  joins at the tick it was added.

- ``watch [KEYEXPR]`` (default ``misc/R/**``): subscribes and prints every message that arrives,
  decoded, one JSON line each: ``{"key": ..., "encoding": ..., "schema": "misc-tick/1", "fields":
  {...}}`` (a payload that does not decode: ``"schema": null`` and ``"error"``).  Runs until
  Ctrl-C / SIGTERM, ``--count N`` messages or ``--seconds S``; exit 0.

Exit status: 0 ok, 1 refused, 3 no answer from the world, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import subprocess
import sys
import threading
import time

import msgpack
import zenoh

from misc_mapstore.cli_args import OneLineParser, cell, count, nonneg_float, outputs_error, positive_float
from misc_mapstore.lifeline import stop_on_signals
from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol import jsonview
from misc_mapstore.protocol.keys import RUN_ID_RULE, Keys, valid_run_id
from misc_mapstore.protocol.lattice import WRITER_ID_RULE, valid_writer_id
from misc_mapstore.protocol.messages import Control
from misc_mapstore.zenoh_cfg import (
    add_zenoh_args,
    config_from_args,
    default_connect,
    open_retry,
    token_runs,
    zenoh_reason,
)


def ask_reports(session, keys: Keys, timeout: float, *, final_only: bool = False) -> list[dict]:
    """The ``misc-report/1`` answers to a get on ``misc/R/report``: the world's (final once the run is
    over, the report so far before: ``final`` false), or ``[]`` (no world answered in ``timeout``);
    ``final_only``: the final ones only.
    misc-sim and misc-ros2 ask it whether a report put on the key is the world's."""
    from misc_world.core.metrics import report_of

    out = []
    with contextlib.suppress(Exception):
        for r in session.get(keys.report, timeout=timeout):
            if r.ok is not None and (rep := report_of(r.ok.payload.to_bytes(), final_only=final_only)) is not None:
                out.append(rep)
    return out


def _common_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", default="misc", help="run id (default misc)")
    p.add_argument("--timeout", type=positive_float, default=5.0,
                   help="seconds to wait for the router and the world's answer (default 5)")
    add_zenoh_args(p, connects_by_default=True, mode_default_help="client")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="misc-ctl", description="Control a running MISC run: status, kill, add, watch.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples (the endpoint and run id misc-sim prints at its start):\n"
               "  misc-ctl --connect tcp/127.0.0.1:7447 --run demo status\n"
               "  misc-ctl --connect tcp/127.0.0.1:7447 --run demo kill 2\n"
               "  misc-ctl --connect tcp/127.0.0.1:7447 --run demo add 4 --at 32,1\n"
               "  misc-ctl --connect tcp/127.0.0.1:7447 --run demo watch 'misc/demo/progress'\n"
               "the options before the command may also follow it (misc-ctl status --run demo).\n"
               "exit status: 0 ok, 1 refused, 2 bad arguments, 3 no answer")
    _common_options(p)
    # the same options after the command (misc-ctl status --connect ...: 'unrecognized arguments'
    # before); given there, they replace the ones before it
    common = argparse.ArgumentParser(add_help=False)
    _common_options(common)
    for action in common._actions:
        action.default = argparse.SUPPRESS
    sub = p.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    sub.add_parser("status", help="tick, live/failed robots, coverage", parents=[common],
                   description="The world's status of the run, as JSON: tick, live, failed and lost robots, each "
                               "robot's state, coverage, moves and rejected messages.")
    k = sub.add_parser("kill", help="fail a robot at once", parents=[common],
                       description="Fail a robot at once, as a crash would: its body stays where it stands and "
                                   "its agent ends; a killed robot cannot rejoin.")
    k.add_argument("robot", help="robot id")
    a = sub.add_parser("add", help="add a robot: reserve its cell, start a local misc-agent", parents=[common],
                       description="Add a robot: the world reserves its cell, then this command starts a "
                                   "misc-agent for it on this machine (--no-agent: start it yourself, with "
                                   "misc-agent --start ROW,COL).")
    a.add_argument("robot", help="robot id of the new robot (letters, digits, '_', '.', '-'; not one that "
                                 "joined the run already)")
    a.add_argument("--at", type=cell, default=None, metavar="ROW,COL", help="start cell (default: the world picks)")
    a.add_argument("--policy", choices=("rejoin", "paper"), default="rejoin",
                   help="the started misc-agent's --policy (default rejoin)")
    a.add_argument("--agent-log", default=None, metavar="FILE", help="the agent's output (default misc-agent-ID.log)")
    a.add_argument("--no-agent", action="store_true", help="only reserve; start the agent yourself")
    a.add_argument("--hold", type=nonneg_float, default=0.0, metavar="S",
                   help="lockstep: the world's clock waits up to S seconds for the new robot to join "
                        "(default 0: the clock goes on)")
    w = sub.add_parser("watch", help="print every message on KEYEXPR decoded, one JSON line each", parents=[common],
                       description="Subscribe to KEYEXPR (default misc/R/**) and print every message decoded, "
                                   "one JSON line each: key, encoding, schema, fields.")
    w.add_argument("keyexpr", nargs="?", default=None, help="key expression (default misc/R/**)")
    w.add_argument("--count", type=count, default=0, metavar="N", help="stop after N messages (default: no limit)")
    w.add_argument("--seconds", type=nonneg_float, default=0.0, metavar="S", help="stop after S seconds (default: none)")
    return p


def ask(session: zenoh.Session, keys: Keys, ctl: Control, timeout: float, *, hold: float = 0.0,
        at: int | None = None) -> dict | None:
    """One control query.  ``hold`` (add, lockstep): the world's clock waits up to that long for the
    robot to join; ``at``: do the kill/add at that tick instead of now."""
    payload = wire.encode(ctl)
    params = [f"hold={hold:g}"] if hold > 0 else []
    if at is not None:
        params.append(f"at={int(at)}")
    selector = f"{keys.ctl}?{';'.join(params)}" if params else keys.ctl
    enc = zenoh.Encoding(jsonview.encoding_of(ctl))
    for r in session.get(selector, payload=payload, encoding=enc, timeout=timeout):
        if r.ok is None:
            continue
        ans = answer_of(r.ok.payload.to_bytes())
        if isinstance(ans, dict):
            return ans
    return None


def answer_of(data: bytes) -> dict | None:
    """A ctl answer: a JSON object (what the world sends), or a msgpack map."""
    try:
        ans = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        try:
            ans = msgpack.unpackb(data, raw=False)
        except Exception:  # noqa: BLE001 - not msgpack either
            return None
    return ans if isinstance(ans, dict) else None


def watch_line(key: str, payload: bytes, encoding: str | None, kind: str = "put") -> str:
    """One output line of ``misc-ctl watch``.  A delete (``z_delete``, ``session.delete``) says so, with
    ``"kind": "delete"``, rather than being shown as an empty message that fails to decode; a payload that
    is no message but is text (``z_put -p 'hello'``) shows its ``text`` beside the error."""
    if kind == "delete":
        return json.dumps({"key": key, "kind": "delete"}, separators=(",", ":"))
    line = {"key": key, "encoding": encoding, **jsonview.describe(payload, encoding)}
    if "error" in line and payload:
        with contextlib.suppress(UnicodeDecodeError):
            text = payload.decode("utf-8")
            if text.isprintable():
                line["text"] = text[:200]
    return json.dumps(line, separators=(",", ":"))


def watch(session: zenoh.Session, keyexpr: str, count: int, seconds: float) -> int:
    inbox: queue.Queue = queue.Queue()
    stop = threading.Event()
    stop_on_signals(stop)
    sub = session.declare_subscriber(
        keyexpr, lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes(), str(s.encoding),
                                      "delete" if s.kind == zenoh.SampleKind.DELETE else "put")))
    print(f"misc-ctl: watching {keyexpr}", file=sys.stderr, flush=True)
    end = time.monotonic() + seconds if seconds > 0 else None
    n = 0
    try:
        while not stop.is_set() and (count <= 0 or n < count):
            if end is not None and time.monotonic() >= end:
                break
            try:
                key, payload, enc, kind = inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            if not emit(watch_line(key, payload, enc, kind)):
                break
            n += 1
    finally:
        sub.undeclare()
    return 0


def config_identity(path: str | None) -> str | None:
    """Whom a zenoh config file authenticates as (its TLS client certificate or its user name), None when
    it names nobody or cannot be read (the session then says why)."""
    if not path:
        return None
    try:
        cfg = zenoh.Config.from_file(path)
        cert = json.loads(cfg.get_json("transport/link/tls/connect_certificate"))
        user = json.loads(cfg.get_json("transport/auth/usrpwd/user"))
    except Exception:  # noqa: BLE001 - zenoh's own error type, or not JSON
        return None
    if cert:
        return f"the certificate {cert}"
    if user:
        return f"the user {user!r}"
    return None


def start_agent(args, cell) -> subprocess.Popen:
    code = "import sys; from misc_agent.agent import main as _m; sys.exit(_m())"
    cmd = [sys.executable, "-c", code, "--run", args.run, "--robot", args.robot, "--policy", args.policy,
           "--start", f"{cell[0]},{cell[1]}"]
    for ep in args.connect:
        cmd += ["--connect", ep]
    for ep in args.listen:
        cmd += ["--listen", ep]
    if args.zenoh_config:
        cmd += ["--zenoh-config", args.zenoh_config]
    if args.mode:
        cmd += ["--mode", args.mode]
    log_path = args.agent_log or f"misc-agent-{args.robot}.log"
    with open(log_path, "ab") as log:
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)


def _no_answer_hint(session: zenoh.Session, keys: Keys, timeout: float) -> str:
    """Why the world did not answer, as far as the router tells: a --run typo names the runs whose world is
    there (as misc-agent's spawn timeout does); before, only "no answer from the world of run 'typo'"."""
    try:
        up, runs = token_runs(session, keys.world_token, keys.run, min(timeout, 1.0))
    except Exception:  # noqa: BLE001 - the router is gone: nothing more to say
        return ""
    if up:
        return f" within {timeout:g} s (--timeout): its world is up"
    if runs:
        return f": no world on run {keys.run}, but this router has the world of run {', '.join(runs)}: check --run"
    # a world whose router was just started again takes a few seconds to connect again (Zenoh's reconnect
    # backoff): said, so that a user who restarted the store tries again rather than thinks the run gone
    return (": no world on this router (its run is over, or not started, or it is still connecting again after "
            "a router restart: try again in a few seconds)")


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if not valid_run_id(args.run):
        p.error(f"bad run id {args.run!r}: {RUN_ID_RULE}")
    robot = getattr(args, "robot", "")
    if args.command in ("kill", "add") and not valid_writer_id(robot):
        p.error(f"bad robot id {robot!r}: {WRITER_ID_RULE}")
    if args.command == "add" and not args.no_agent:
        # said before the world reserves the robot's cell (before: a NotADirectoryError traceback after it,
        # no agent started and the reservation left to end as add-never-joined)
        log_path = args.agent_log or f"misc-agent-{robot}.log"
        if (err := outputs_error([("--agent-log", log_path)])) is not None:
            p.error(err)
        if (who := config_identity(args.zenoh_config)) is not None:
            # the local agent gets misc-ctl's --zenoh-config: with the ctl identity of deploy/README, whom the
            # access control lets write nothing, its token and body request were dropped and it gave up after
            # --spawn-timeout (status 3), the reservation ending as add-never-joined
            p.error(f"add {robot}: the local misc-agent would connect as {who} of --zenoh-config "
                    f"{args.zenoh_config}, not as robot {robot}: give --no-agent and start misc-agent --robot "
                    f"{robot} with robot {robot}'s own config (deploy/README.md)")
    if args.command == "watch":
        if args.count < 0 or args.seconds < 0:
            p.error("--count and --seconds must not be negative")
        if args.keyexpr is not None:
            try:
                zenoh.KeyExpr(args.keyexpr)
            except Exception as e:  # noqa: BLE001 - zenoh's own error type
                p.error(f"bad key expression {args.keyexpr!r}: {zenoh_reason(e)}")
    at = getattr(args, "at", None)  # add --at ROW,COL: parsed (and refused, naming --at) by argparse
    default_connect(args)
    mode = args.mode or "client"
    try:
        conf = config_from_args(args, mode)
    except ValueError as e:
        p.error(str(e))
    keys = Keys(args.run)
    try:
        session = open_retry(conf, args.timeout)
    except RuntimeError as e:
        # with only --listen (or --zenoh-config) there is no --connect to name: it read "cannot reach zenoh at : ..."
        where = (", ".join(args.connect) or ", ".join(f"--listen {x}" for x in args.listen or ())
                 or f"--zenoh-config {args.zenoh_config}")
        print(f"misc-ctl: cannot reach zenoh at {where}: {e}", file=sys.stderr)
        return 3
    if args.command == "watch":
        try:
            return watch(session, args.keyexpr or keys.everything, args.count, args.seconds)
        except zenoh.ZError as e:
            print(f"misc-ctl: watch {args.keyexpr}: {e}", file=sys.stderr)
            return 2
        finally:
            session.close()
    why = ""
    try:
        ans = ask(session, keys, Control(args.command, robot or "", at), args.timeout,
                  hold=getattr(args, "hold", 0.0) or 0.0)
        if ans is None:
            why = _no_answer_hint(session, keys, args.timeout)
    finally:
        session.close()
    if ans is None:
        print(f"misc-ctl: no answer from the world of run {args.run!r}{why}", file=sys.stderr)
        return 3
    if args.command == "add" and ans.get("ok") and not args.no_agent:
        proc = start_agent(args, tuple(ans["cell"]))
        ans["agent_pid"] = proc.pid
    emit(json.dumps(ans, indent=1))  # misc-ctl status | head -3: no BrokenPipeError traceback
    return 0 if ans.get("ok") else 1


def emit(line: str) -> bool:
    """Print one line (flushed); False when nobody reads stdout any more (a closed pipe, ``| head``):
    stdout then goes to /dev/null, so neither this print nor the flush at exit raises."""
    try:
        print(line, flush=True)
        return True
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return False


if __name__ == "__main__":
    sys.exit(main())
