"""The Zenoh world process (``misc-world run``): a thin shell around :class:`misc_world.core.WorldCore`.

What it does on the wire (keys from ``misc_mapstore.keys``, run ``R``):

- liveliness token ``misc/R/world``;
- queryable ``misc/R/robot/*/spawn``: ``SpawnRequest`` -> ``SpawnReply`` (a blocked or occupied cell is
  refused with the reason; a request without a cell gets the map's/``--start`` cell for that id, or a
  free cell for a robot added mid-run);
- liveliness subscriber ``misc/R/robot/*``: a token that goes away fails its robot (its body stays);
  a token lost together with the world's own router link (the router restarted) is not a failure: the
  robot is failed only if its token has not come back a few seconds after the link is up again;
- rejoin (``--rejoin-grace S`` > 0, for robots on Wi-Fi): a robot lost (token gone, or silent past the
  deadline) is failed to the others and to the metrics at once (a ``lost``/``deadline`` event; it is
  out of the lockstep barrier, its body an obstacle held where it stopped), but its slot and body wait S
  seconds: a spawn request of that id within them revives it at its body's cell (a ``rejoin`` event,
  the walled-off cells recomputed; the reply is the body's cell and heading) and it is in the barrier
  again from the next tick.  After S seconds the body turns static for good and the robot stays
  failed.  A ``kill`` (ctl, ``?at=T``) is always final.  ``--rejoin-grace 0`` (default): lost is final;
- lockstep clock (default): each tick it publishes every live robot's ``Observation`` on
  ``misc/R/robot/<id>/obs`` and the ``Tick`` on ``misc/R/tick``, gathers one ``ActionMsg`` per robot
  (``misc/R/robot/*/action``, matched by tick number), re-sends the observation to a robot that is late
  (every 0.5 s, lost-message safety) and fails a robot still silent after ``--deadline`` seconds;
- realtime clock (``--clock realtime --rtf X``): a tick every ``TICK_SECONDS / X`` seconds applies every
  robot's latest action for its latest observation (a robot that sent nothing waits); a robot gets a
  new observation after each action applied, so agents act asynchronously;
- ``Progress`` on ``misc/R/progress`` at least once a second;
- the report JSON (``misc-report/1``) put on ``misc/R/report`` (a few times) and answered by a queryable
  on the same key, and written to ``--report FILE``;
- queryable ``misc/R/ctl`` (``Control``): ``status`` (JSON), ``kill ID`` (fail at once), ``add ID
  [cell]`` (checks the id and cell and reserves the cell; the robot itself joins when its agent asks
  to spawn).  Replies are JSON ``{"ok": bool, ...}``.  Selector parameters: ``?at=T`` schedules the
  kill/add for tick T (the kill happens before tick T is planned, as in the in-process engine);
  ``?hold=S`` on an add makes a lockstep clock wait (at most S s) for that robot to join, at T or now.
  misc-sim schedules its ``--kill``/``--add`` this way, so its runs equal the in-process engine's.

The run starts when ``--robots K`` robots have joined (K = 0: as soon as the first robot joins) and
ends when coverage is complete and every robot has ended, at ``--max-ticks``, or when no robot is live.
Anything malformed or unknown on a world key is dropped and counted (``rejected`` in the status and the
report), never a crash.  SIGINT/SIGTERM end the run cleanly (report of what happened so far).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from misc_mapstore import wire
from misc_mapstore.keys import Keys
from misc_mapstore.lattice import Cell, valid_writer_id
from misc_mapstore.messages import (
    Action,
    ActionMsg,
    Control,
    Progress,
    SpawnReply,
    SpawnRequest,
    Status,
)
from misc_world.core import TICK_SECONDS, RobotAction, WorldCore
from misc_world.metrics import RunRecorder
from misc_world.plan import FloorPlan

log = logging.getLogger("misc.world")

RESEND_S = 0.5  # re-send a late robot's observation this often
PROGRESS_S = 0.5  # progress at least this often
PROGRESS_LOG_S = 10.0  # a progress line in the log (stdout, the journal) at least this often
LOST_GRACE_S = 0.3  # a token delete is judged this long after it arrived (is our own link down?)
FIRST_TICK_GRACE_S = 5.0  # extra lockstep deadline for a robot's first action (its replica syncs first)
LINK_BACK_GRACE_S = 3.0  # after our link came back, a robot whose token did not come back is lost
REPORT_PUTS = 3
MAX_MSG_BYTES = 1 << 20
TICK_TIMES_ENV = "MISC_WORLD_TICK_TIMES"  # benchmarks: lockstep per-tick timings (JSON) written to this file


@dataclass
class WorldOptions:
    run: str = "misc"
    clock: str = "lockstep"
    rtf: float = 1.0
    deadline: float = 2.0
    max_ticks: int | None = None  # None: metrics.default_max_ticks once the run starts
    robots: int = 1
    report: str | None = None
    starts: dict[str, Cell] = field(default_factory=dict)
    seed: int = 0
    linger: float = 2.0  # seconds the report queryable stays up after the run
    client_mode: bool = True  # our session reaches the others through a router
    rejoin_grace: float = 0.0  # s a lost robot's body and slot wait for it to come back (0: fail at once)


def known_coverage(covered: int, coverable: int) -> float | None:
    """Covered over coverable cells; None while no coverable cell is known (no robot has joined yet)."""
    return round(covered / coverable, 6) if coverable else None


def progress_line(started: bool, tick: int, covered: int, coverable: int, live, failed) -> str:
    """The world's periodic log line: tick, coverage, live and failed robots."""
    if not started:
        return f"progress: waiting for robots (live {len(live)}: {' '.join(live) or '-'})"
    cov = known_coverage(covered, coverable)
    pct = "-" if cov is None else f"{100 * cov:.1f}%"
    return (f"progress: tick {tick}, coverage {pct} ({covered}/{coverable} cells), live {len(live)}: "
            f"{' '.join(live) or '-'}, failed {len(failed)}: {' '.join(failed) or '-'}")


class WorldNode:
    """The world's Zenoh shell.  All state is touched by the thread running :meth:`run` only;
    Zenoh callbacks just queue what arrived."""

    def __init__(self, session: zenoh.Session, plan: FloorPlan, core: WorldCore, opts: WorldOptions,
                 *, on_tick: Callable[[WorldNode], None] | None = None) -> None:
        self.session = session
        self.plan = plan
        self.core = core
        self.opts = opts
        self.max_ticks: int | None = opts.max_ticks  # the derived default once the run starts, if none given
        self.keys = Keys(opts.run)
        self.inbox: queue.Queue = queue.Queue()
        self.stop_event = threading.Event()
        self.rejected = 0
        self.rejected_why: dict[str, int] = {}
        self.started = False
        self.finished = False
        self.report: dict | None = None
        self.t_start = time.monotonic()
        self.tokens: set[str] = set()  # robot ids whose liveliness token is up
        self.reserved: dict[str, Cell | None] = {}  # ctl add: id -> cell
        self.holds: dict[str, float] = {}  # ctl add with ?hold=S: the clock waits for that robot until then
        self.kill_at: dict[int, list[str]] = {}  # ctl kill with ?at=T
        self.add_at: dict[str, tuple[int, float]] = {}  # ctl add with ?at=T: robot -> (T, hold seconds)
        self.expect: dict[str, int] = {}  # robot -> tick of the last observation sent to it
        self.obs_sent_at: dict[str, float] = {}
        self.last_obs: dict[str, bytes] = {}
        self.acted: set[str] = set()  # robots that sent at least one action
        self.pending: dict[str, ActionMsg] = {}  # robot -> action for expect[robot]
        self._lost: list[tuple[float, str, tuple]] = []  # (time, robot, routers at delete time)
        self._suspect: set[str] = set()  # lost while our own link was down
        self._connected_since: float | None = time.monotonic()
        self.lost_at: dict[str, float] = {}  # suspended robot -> when (it may rejoin until + rejoin_grace)
        self.rejoined: dict[str, int] = {}  # robot -> tick it last rejoined (older actions are stale)
        self._last_progress = 0.0
        self._last_progress_log = time.monotonic()
        self._on_tick = on_tick
        self.grace_ticks = 2 * (plan.rows + plan.cols) + 50
        self._entities: list = []
        self._token = None

    # -- wiring --------------------------------------------------------------------------------

    def declare(self) -> None:
        k = self.keys
        s = self.session
        put = self.inbox.put
        self._token = s.liveliness().declare_token(k.world_token)
        self._entities = [
            s.declare_subscriber(k.all_robots("action"), lambda smp: put(("action", smp))),
            s.liveliness().declare_subscriber(k.robot_tokens, lambda smp: put(("live", smp)), history=True),
            s.declare_queryable(k.all_robots("spawn"), lambda q: put(("spawn", q))),
            s.declare_queryable(k.ctl, lambda q: put(("ctl", q))),
            s.declare_queryable(k.report, lambda q: put(("report", q))),
        ]

    def close(self) -> None:
        for e in self._entities:
            with contextlib.suppress(Exception):
                e.undeclare()
        self._entities = []
        if self._token is not None:
            with contextlib.suppress(Exception):
                self._token.undeclare()
            self._token = None
        # drain queued queries so none waits for its final reply
        while True:
            try:
                kind, item = self.inbox.get_nowait()
            except queue.Empty:
                break
            if kind in ("spawn", "ctl", "report"):
                _drop(item)

    # -- helpers -------------------------------------------------------------------------------

    def reject(self, why: str) -> None:
        self.rejected += 1
        self.rejected_why[why] = self.rejected_why.get(why, 0) + 1
        log.debug("rejected: %s", why)

    def connected(self) -> bool:
        if not self.opts.client_mode:
            return True
        try:
            return bool(self.session.info.routers_zid())
        except Exception:  # noqa: BLE001
            return False

    def _routers(self) -> tuple:
        try:
            return tuple(str(z) for z in self.session.info.routers_zid())
        except Exception:  # noqa: BLE001
            return ()

    def _put(self, key: str, payload: bytes, block: bool = True) -> None:
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        try:
            self.session.put(key, payload, congestion_control=cc)
        except Exception as e:  # noqa: BLE001 - a closing session must not crash the loop
            log.warning("put %s failed: %s", key, e)

    def publish_obs(self, robot: str) -> None:
        obs = self.core.observation(robot)
        self.expect[robot] = obs.tick
        self.last_obs[robot] = wire.encode(obs)
        self.resend_obs(robot)

    def resend_obs(self, robot: str) -> None:
        self.obs_sent_at[robot] = time.monotonic()
        self._put(self.keys.obs(robot), self.last_obs[robot])

    def publish_tick(self, done: bool = False) -> None:
        self._put(self.keys.tick, wire.encode(self.core.tick_message(done=done)))

    def progress(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_progress < PROGRESS_S:
            return
        self._last_progress = now
        rec = self.core.recorder
        msg = Progress(self.core.tick, self.core.tick * TICK_SECONDS, rec.covered_count, rec.coverable_count,
                       tuple(self.core.live()), tuple(self.core.failed()), rec.total_moves, self.finished)
        self._put(self.keys.progress, wire.encode(msg), block=False)
        if force or now - self._last_progress_log >= PROGRESS_LOG_S:
            self._last_progress_log = now
            log.info("%s", progress_line(self.started, self.core.tick, rec.covered_count, rec.coverable_count,
                                         self.core.live(), self.core.failed()))

    def status(self) -> dict:
        rec = self.core.recorder
        return {
            "ok": True, "run": self.opts.run, "tick": self.core.tick, "started": self.started,
            "finished": self.finished, "clock": self.opts.clock,
            "live": self.core.live(), "failed": self.core.failed(),
            "lost": sorted(self.core.held), "rejoin_grace": self.opts.rejoin_grace,
            "robots": {r: s.status for r, s in self.core.slots.items()},
            "covered": rec.covered_count, "coverable": rec.coverable_count,
            "coverage": known_coverage(rec.covered_count, rec.coverable_count), "total_moves": rec.total_moves,
            "rejected": self.rejected, "rejected_why": dict(self.rejected_why),
        }

    # -- events --------------------------------------------------------------------------------

    def pump(self, timeout: float) -> None:
        """Handle queued events for up to ``timeout`` seconds (returns early after the first batch)."""
        try:
            item = self.inbox.get(timeout=max(0.0, timeout))
        except queue.Empty:
            item = None
        while item is not None:
            self.handle(*item)
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                item = None
        self._judge_lost()

    def handle(self, kind: str, item) -> None:
        try:
            if kind == "action":
                self.on_action(item)
            elif kind == "live":
                self.on_live(item)
            elif kind == "spawn":
                self.on_spawn(item)
            elif kind == "ctl":
                self.on_ctl(item)
            elif kind == "report":
                self.on_report_query(item)
        except Exception as e:  # noqa: BLE001 - nothing from the wire may crash the world
            self.reject(f"{kind}: {type(e).__name__}")
            log.exception("error handling %s", kind)
            if kind in ("spawn", "ctl", "report"):
                _drop(item)

    def on_action(self, sample) -> None:
        key_robot = self.keys.robot_of(str(sample.key_expr))
        payload = sample.payload.to_bytes()
        if len(payload) > MAX_MSG_BYTES:
            self.reject("action: oversized")
            return
        try:
            msg = wire.decode(payload, ActionMsg, rows=self.plan.rows, cols=self.plan.cols)
        except wire.WireError:
            self.reject("action: malformed")
            return
        if msg.robot != key_robot or msg.announce.robot != msg.robot:
            self.reject("action: robot id does not match key")
            return
        slot = self.core.slots.get(msg.robot)
        if slot is None or slot.status != Status.RUNNING.value:
            self.reject("action: robot not live")
            return
        exp = self.expect.get(msg.robot)
        if msg.tick < self.rejoined.get(msg.robot, -1):
            return  # from before it was lost (re-sent on reconnection): stale, ignore quietly
        if exp is None or msg.tick != exp:
            if exp is None or msg.tick > exp:
                self.reject("action: wrong tick")
            return  # a late duplicate of an action already applied: ignore quietly
        if msg.delta_seq < slot.delta_seq:
            self.reject("action: delta_seq went back")
            return
        self.pending[msg.robot] = msg
        self.acted.add(msg.robot)

    def on_live(self, sample) -> None:
        rid = self.keys.robot_of(str(sample.key_expr))
        key = str(sample.key_expr)
        if rid is None or key != self.keys.robot_token(rid) or not valid_writer_id(rid):
            return  # a token deeper in the tree: not a robot
        if sample.kind == zenoh.SampleKind.PUT:
            self.tokens.add(rid)
            self._suspect.discard(rid)
            return
        self.tokens.discard(rid)
        self._lost.append((time.monotonic(), rid, self._routers()))

    def _judge_lost(self) -> None:
        now = time.monotonic()
        if self._lost:
            keep = []
            for t, rid, routers in self._lost:
                if now - t < LOST_GRACE_S:
                    keep.append((t, rid, routers))
                    continue
                if rid in self.tokens:
                    continue  # came back already
                if self.opts.client_mode and (not self.connected() or self._routers() != routers):
                    self._suspect.add(rid)  # our own link went down with it
                    continue
                self._fail_lost(rid, "lost")
            self._lost = keep
        conn = self.connected()
        if not conn:
            self._connected_since = None
        elif self._connected_since is None:
            self._connected_since = now
            log.info("router link up again; re-sending observations")
            self.obs_sent_at = {r: 0.0 for r in self.obs_sent_at}
        if self._suspect and conn and self._connected_since is not None and \
                now - self._connected_since > LINK_BACK_GRACE_S:
            for rid in sorted(self._suspect):
                if rid not in self.tokens:
                    self._fail_lost(rid, "lost")
            self._suspect.clear()
        for rid, t in list(self.lost_at.items()):
            if now - t > self.opts.rejoin_grace:
                del self.lost_at[rid]
                if self.core.expire(rid):
                    log.info("robot %s did not come back within %.0f s: failed for good", rid,
                             self.opts.rejoin_grace)

    def _fail_lost(self, rid: str, why: str) -> None:
        slot = self.core.slots.get(rid)
        if slot is None:
            return
        msg = self.pending.get(rid)
        if msg is not None and msg.action == Action.STOP.value:
            return  # it said goodbye and left: the STOP is applied with the tick
        if self.opts.rejoin_grace > 0:
            if self.core.suspend(rid, why):
                self.lost_at[rid] = time.monotonic()
                self.pending.pop(rid, None)
                log.info("robot %s lost (%s) at tick %d; its body and slot wait %.0f s for it to rejoin", rid,
                         why, self.core.tick, self.opts.rejoin_grace)
            return
        if self.core.fail(rid, why):
            log.info("robot %s failed (%s) at tick %d", rid, why, self.core.tick)
            self.pending.pop(rid, None)

    def rejoin(self, rid: str) -> bool:
        """A suspended robot asked for its body again (a spawn request within the grace): it runs
        again from its body's cell; in lockstep it is in the barrier from the next tick on."""
        if self.finished or not self.core.revive(rid):
            return False
        self.lost_at.pop(rid, None)
        self._suspect.discard(rid)
        self._lost = [x for x in self._lost if x[1] != rid]
        self.pending.pop(rid, None)
        self.expect.pop(rid, None)
        self.acted.discard(rid)  # its first action again gets the extra time (its replica re-syncs)
        self.rejoined[rid] = self.core.tick
        st = self.core.engine.state(rid)
        log.info("robot %s rejoined at %s heading %d (tick %d)", rid, list(st.cell), st.heading, self.core.tick)
        if self.started and self.opts.clock == "realtime":
            self.publish_obs(rid)
        return True

    # -- spawn -----------------------------------------------------------------------------------

    def on_spawn(self, query) -> None:
        rid = self.keys.robot_of(str(query.key_expr))
        try:
            if rid is None or not valid_writer_id(rid) or str(query.key_expr) != self.keys.spawn(rid):
                self.reject("spawn: bad key")
                return
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if payload:
                try:
                    req = wire.decode(payload, SpawnRequest, rows=self.plan.rows, cols=self.plan.cols)
                except wire.WireError as e:
                    self.reject("spawn: malformed")
                    self._reply(query, SpawnReply(rid, False, None, 0, reason=f"malformed spawn request: {e}"))
                    return
            else:
                req = SpawnRequest(rid, None)
            if req.robot != rid:
                self.reject("spawn: robot id does not match key")
                self._reply(query, SpawnReply(rid, False, None, 0, reason="robot id does not match the key"))
                return
            self._reply(query, self.spawn(rid, req.start))
        finally:
            _drop(query)

    def _reply(self, query, msg) -> None:
        query.reply(query.key_expr, wire.encode(msg))

    def spawn(self, rid: str, start: Cell | None) -> SpawnReply:
        core, plan = self.core, self.plan
        base = dict(rows=plan.rows, cols=plan.cols, cell_size=float(plan.cell_size), run=self.opts.run)
        slot = core.slots.get(rid)
        if slot is not None and rid in core.held and self.rejoin(rid):
            st = core.engine.state(rid)  # the body is where it stopped, whatever cell was asked for
            return SpawnReply(rid, True, st.cell, st.heading, tick=core.tick, **base)
        if slot is not None:
            if slot.status == Status.RUNNING.value:
                st = core.engine.state(rid)  # a retry of a spawn already granted
                if start is None or tuple(start) == slot.start or tuple(start) == st.cell:
                    return SpawnReply(rid, True, st.cell, st.heading, tick=core.tick, **base)
            why = " and cannot rejoin" if slot.status == Status.FAILED.value else ""
            return SpawnReply(rid, False, None, 0, reason=f"robot {rid} already joined this run "
                              f"(status {slot.status}){why}", tick=core.tick, **base)
        if self.finished:
            return SpawnReply(rid, False, None, 0, reason="the run is over", tick=core.tick, **base)
        cell = tuple(start) if start is not None else None
        if cell is not None:
            holder = next((r for r, c in self.reserved.items() if c == cell and r != rid), None)
            if holder is not None:
                return SpawnReply(rid, False, None, 0, reason=f"cell {list(cell)} is reserved for robot {holder}",
                                  tick=core.tick, **base)
        if cell is None:
            cell = self.reserved.get(rid)
        if cell is None:
            try:
                cell = self.default_cell(rid)
            except ValueError as e:
                return SpawnReply(rid, False, None, 0, reason=str(e), tick=core.tick, **base)
        from misc_world.starts import start_heading

        heading = start_heading(plan, cell)
        try:
            st = core.spawn(rid, cell, heading, initial=not self.started)
        except ValueError as e:
            return SpawnReply(rid, False, None, 0, reason=str(e), tick=core.tick, **base)
        self.reserved.pop(rid, None)
        self.holds.pop(rid, None)
        log.info("robot %s joined at %s heading %d (tick %d)", rid, list(cell), heading, core.tick)
        if self.started and self.opts.clock == "realtime":
            self.publish_obs(rid)
        return SpawnReply(rid, True, st.cell, st.heading, tick=core.tick, **base)

    def occupied_cells(self, robot: str | None = None) -> set[Cell]:
        """Cells of every body, plus cells reserved (``ctl add``) for robots other than ``robot``."""
        cells = set(self.core.engine.occupied().values())
        cells |= {c for r, c in self.reserved.items() if c is not None and r != robot}
        return cells

    def default_cell(self, rid: str) -> Cell:
        """The map's (or ``--start``) cell for this id, else a free cell (ValueError if none)."""
        from misc_world.starts import pick_add_cell

        if rid in self.opts.starts:
            return self.opts.starts[rid]
        if not self.started:
            cell = self.initial_start(rid)
            if cell is not None:
                return cell
        from misc_world.floorplan import MapError

        try:
            cell = pick_add_cell(self.plan, self.occupied_cells(rid), self.core.recorder.covered)
        except MapError as e:
            raise ValueError(str(e)) from None
        return tuple(cell)

    def initial_start(self, rid: str) -> Cell | None:
        from misc_world.starts import resolve_starts

        k = max(self.opts.robots, len(self.core.slots) + 1)
        ids = [str(i) for i in range(1, k + 1)]
        if rid not in ids:
            return None
        from misc_world.floorplan import MapError

        try:
            starts = resolve_starts(self.plan, k, self.opts.starts)
        except MapError:
            return None
        cell = starts.get(rid)
        if cell is None or tuple(cell) in set(self.core.engine.occupied().values()):
            return None
        return tuple(cell)

    # -- control ---------------------------------------------------------------------------------

    def on_ctl(self, query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                ctl = wire.decode(payload, Control, rows=self.plan.rows, cols=self.plan.cols)
            except wire.WireError as e:
                self.reject("ctl: malformed")
                answer = {"ok": False, "reason": f"malformed control message: {e}"}
            else:
                hold, at = _ctl_params(query)
                if at is not None and ctl.command in ("kill", "add"):
                    answer = self.schedule(ctl, at, hold)
                else:
                    answer = self.control(ctl)
                    if ctl.command == "add" and answer.get("ok") and hold > 0 and self.opts.clock == "lockstep":
                        self.holds[ctl.robot] = time.monotonic() + hold
                        answer["hold_s"] = hold
            query.reply(query.key_expr, json.dumps(answer).encode())
        finally:
            _drop(query)

    def control(self, ctl: Control) -> dict:
        core = self.core
        if ctl.command == "status":
            return self.status()
        rid = ctl.robot
        if not valid_writer_id(rid):
            return {"ok": False, "reason": f"bad robot id {rid!r}"}
        if ctl.command == "kill":
            slot = core.slots.get(rid)
            if slot is None:
                return {"ok": False, "reason": f"robot {rid} is not in this run"}
            if core.expire(rid):  # lost and waiting to rejoin: failed for good now
                self.lost_at.pop(rid, None)
                log.info("robot %s (lost) killed by control at tick %d", rid, core.tick)
                return {"ok": True, "robot": rid, "tick": core.tick, "cell": list(core.engine.state(rid).cell)}
            if slot.status != Status.RUNNING.value:
                return {"ok": False, "reason": f"robot {rid} is not running (status {slot.status})"}
            self.pending.pop(rid, None)
            core.fail(rid, "kill")
            log.info("robot %s killed by control at tick %d", rid, core.tick)
            return {"ok": True, "robot": rid, "tick": core.tick, "cell": list(core.engine.state(rid).cell)}
        if ctl.command == "add":
            if self.finished:
                return {"ok": False, "reason": "the run is over"}
            if rid in core.slots:
                return {"ok": False, "reason": f"robot {rid} already joined this run"}
            if ctl.cell is not None:
                cell = tuple(ctl.cell)
                if not self.plan.is_free(cell):
                    return {"ok": False, "reason": f"cell {list(cell)} is blocked or outside the map"}
                if cell in self.occupied_cells(rid):
                    return {"ok": False, "reason": f"cell {list(cell)} is occupied"}
            else:
                try:
                    cell = self.default_cell(rid)
                except ValueError as e:
                    return {"ok": False, "reason": str(e)}
            self.reserved[rid] = cell
            return {"ok": True, "robot": rid, "cell": list(cell), "tick": core.tick,
                    "note": "reserved; the robot joins when its agent asks to spawn"}
        return {"ok": False, "reason": f"unknown command {ctl.command!r}"}

    def schedule(self, ctl: Control, at: int, hold: float) -> dict:
        """``kill``/``add`` at tick ``at`` (``misc/R/ctl?at=T[;hold=S]``): the kill happens before the
        robots plan tick T (as in the in-process engine); the add stops the lockstep clock at tick T
        until that robot joins (at most ``hold`` s, default 30), the world choosing its cell then."""
        rid = ctl.robot
        if not valid_writer_id(rid):
            return {"ok": False, "reason": f"bad robot id {rid!r}"}
        if self.finished:
            return {"ok": False, "reason": "the run is over"}
        if ctl.command == "kill":
            self.kill_at.setdefault(at, []).append(rid)
            return {"ok": True, "robot": rid, "scheduled": at}
        if rid in self.core.slots:
            return {"ok": False, "reason": f"robot {rid} already joined this run"}
        if ctl.cell is not None:
            cell = tuple(ctl.cell)
            if not self.plan.is_free(cell):
                return {"ok": False, "reason": f"cell {list(cell)} is blocked or outside the map"}
            self.reserved[rid] = cell
        self.add_at[rid] = (at, hold if hold > 0 else 30.0)
        return {"ok": True, "robot": rid, "scheduled": at, "cell": list(ctl.cell) if ctl.cell else None}

    def run_schedule(self) -> None:
        """Scheduled kills and adds due at the current tick."""
        t = self.core.tick
        for at in sorted(a for a in self.kill_at if a <= t):
            for rid in self.kill_at.pop(at):
                self.pending.pop(rid, None)
                self.lost_at.pop(rid, None)
                if self.core.fail(rid, "kill") or self.core.expire(rid):
                    log.info("robot %s killed at tick %d (scheduled for %d)", rid, t, at)
        for rid, (at, hold) in list(self.add_at.items()):
            if at <= t:
                del self.add_at[rid]
                if rid not in self.core.slots and self.opts.clock == "lockstep":
                    self.holds[rid] = time.monotonic() + hold

    def on_report_query(self, query) -> None:
        try:
            if self.report is not None:
                query.reply(self.keys.report, json.dumps(self.report).encode())
        finally:
            _drop(query)

    # -- the clock -------------------------------------------------------------------------------

    def wait_for_start(self) -> None:
        while not self.stop_event.is_set():
            self.pump(0.1)
            self.progress()
            n = len(self.core.slots)
            if (self.opts.robots > 0 and n >= self.opts.robots) or (self.opts.robots <= 0 and n > 0):
                self.started = True
                self.t_start = time.monotonic()
                if self.max_ticks is None:
                    self.max_ticks = self.core.recorder.default_max_ticks()
                log.info("run %s starts with %d robots", self.opts.run, n)
                return

    def run(self) -> dict:
        self.wait_for_start()
        if self.started:
            if self.opts.clock == "realtime":
                self.run_realtime()
            else:
                self.run_lockstep()
        return self.finish()

    def ended(self) -> bool:
        """Run over: max ticks, nobody live, or coverage complete and the grace period for the robots
        to end on their own is over (the in-process runner's rule: 2 * (rows + cols) + 50 ticks)."""
        core = self.core
        if core.tick >= (self.max_ticks or 0) or not core.live():
            return True
        mk = core.recorder.makespan
        return mk is not None and core.tick - mk >= self.grace_ticks

    def _step(self, actions: dict[str, ActionMsg]) -> None:
        ras = {}
        for rid, m in actions.items():
            ann = m.announce
            ras[rid] = RobotAction(Action(m.action), ann, m.delta_seq, fallback=m.fallback, events=m.events)
        self.core.step(ras)
        if self._on_tick is not None:
            self._on_tick(self)

    def wait_holds(self) -> None:
        """Lockstep: an ``add`` with ``?hold=S`` stops the clock until that robot joins (at most S s)."""
        while self.holds and not self.stop_event.is_set():
            now = time.monotonic()
            for rid, until in list(self.holds.items()):
                if rid in self.core.slots or now > until:
                    if rid not in self.core.slots:
                        log.info("robot %s did not join within its hold; the clock goes on", rid)
                    del self.holds[rid]
            if self.holds:
                self.pump(0.05)
                self.progress()

    def run_lockstep(self) -> None:
        core = self.core
        times: list[tuple[int, float, float, float]] = []  # (robots, obs sent, all actions in, stepped)
        while not self.stop_event.is_set():
            self.run_schedule()
            self.wait_holds()
            if self.ended():
                break
            barrier = set(core.live())
            self.pending = {}
            t_pub = time.perf_counter()
            for rid in barrier:
                self.publish_obs(rid)
            self.publish_tick()
            t0 = time.monotonic()
            paused = 0.0
            while not self.stop_event.is_set():
                now = time.monotonic()
                barrier &= set(core.live())
                missing = barrier - self.pending.keys()
                if not missing:
                    break
                if not self.connected():  # our router is gone: the clock stops, nobody is blamed
                    paused = now - t0
                    self.pump(0.05)
                    continue
                late = [r for r in missing if now - self.obs_sent_at.get(r, 0.0) >= RESEND_S]
                if late:
                    for r in sorted(late):
                        self.resend_obs(r)
                    self.publish_tick()
                waited = now - t0 - paused
                if waited > self.opts.deadline and self._connected_since is not None and \
                        now - self._connected_since > self.opts.deadline:
                    # a robot's first tick gets FIRST_TICK_GRACE_S more (its replica is still syncing)
                    late = [r for r in sorted(missing)
                            if r in self.acted or waited > self.opts.deadline + FIRST_TICK_GRACE_S]
                    for r in late:
                        log.info("robot %s missed the %.1fs deadline at tick %d", r, self.opts.deadline, core.tick)
                        self._fail_lost(r, "deadline")
                    if late:
                        continue
                self.pump(min(RESEND_S, max(0.02, self.opts.deadline - waited)))
                self.progress()
            if self.stop_event.is_set():
                break
            acts = {r: m for r, m in self.pending.items() if r in set(core.live())}
            self.pending = {}
            t_in = time.perf_counter()
            self._step(acts)
            self.progress()
            times.append((len(barrier), t_pub, t_in, time.perf_counter()))
        _write_tick_times(times)

    def run_realtime(self) -> None:
        core = self.core
        period = TICK_SECONDS / self.opts.rtf
        for rid in core.live():
            self.publish_obs(rid)
        self.publish_tick()
        next_t = time.monotonic() + period
        while not self.stop_event.is_set() and not self.ended():
            while not self.stop_event.is_set():
                now = time.monotonic()
                if now >= next_t:
                    break
                self.pump(next_t - now)
            if self.stop_event.is_set():
                break
            self.run_schedule()
            live = set(core.live())
            acts = {r: m for r, m in self.pending.items() if r in live}
            self.pending = {}
            self._step(acts)
            live = set(core.live())
            now = time.monotonic()
            for rid in sorted(live):
                if rid in acts or rid not in self.expect:
                    self.publish_obs(rid)
                elif now - self.obs_sent_at.get(rid, 0.0) > 4 * RESEND_S:
                    self.resend_obs(rid)  # lost-message safety: same observation again
            self.publish_tick()
            self.progress()
            next_t += period
            if next_t < time.monotonic() - period:
                next_t = time.monotonic() + period

    def finish(self) -> dict:
        self.finished = True
        core = self.core
        self.publish_tick(done=True)
        rep = core.recorder.report(time.monotonic() - self.t_start)
        rep["rejected_messages"] = self.rejected
        rep["run"] = self.opts.run
        limit = self.max_ticks if self.max_ticks is not None else self.core.recorder.default_max_ticks()
        rep["max_ticks"] = limit
        rep["stopped_at_max_ticks"] = core.tick >= limit and not rep["complete"]
        if rep["stopped_at_max_ticks"]:
            from misc_world.metrics import max_ticks_line

            log.warning("%s", max_ticks_line("misc-world", rep, limit, self.opts.max_ticks is None))
        self.report = rep
        if self.opts.report:
            p = Path(self.opts.report)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(rep, indent=1) + "\n")
        data = json.dumps(rep).encode()
        self.progress(force=True)
        end = time.monotonic() + self.opts.linger
        for i in range(REPORT_PUTS):
            self._put(self.keys.report, data)
            self.pump(0.2 if i < REPORT_PUTS - 1 else 0.0)
        last_done = time.monotonic()
        while not self.stop_event.is_set() and time.monotonic() < end:
            self.pump(0.1)
            if time.monotonic() - last_done >= RESEND_S:  # for a robot whose link comes back just now
                last_done = time.monotonic()
                self.publish_tick(done=True)
        log.info("run %s ended at tick %d: %d/%d cells, complete=%s", self.opts.run, core.tick,
                 rep["covered_cells"], rep["coverable_cells"], rep["complete"])
        return rep


def _write_tick_times(times: list[tuple[int, float, float, float]]) -> None:
    """``MISC_WORLD_TICK_TIMES=FILE``: per lockstep tick the robots waited for, the seconds from the
    observations sent to the last action in (``wait``) and the step after it (``step``); ``t0``/``t1``
    the first tick's start and the last one's end (``time.perf_counter``, the system's monotonic clock)."""
    path = os.environ.get(TICK_TIMES_ENV)
    if not path:
        return
    try:
        Path(path).write_text(json.dumps({"t0": times[0][1] if times else None, "t1": times[-1][3] if times else None,
                                          "robots": [t[0] for t in times],
                                          "wait": [round(t[2] - t[1], 7) for t in times],
                                          "step": [round(t[3] - t[2], 7) for t in times]}))
    except OSError as e:
        log.warning("cannot write tick times to %s: %s", path, e)


def _ctl_params(query) -> tuple[float, int | None]:
    """``hold`` (seconds, 0..120) and ``at`` (tick) parameters of a ctl query; bad values are ignored."""
    hold, at = 0.0, None
    try:
        params = query.parameters
        v = params.get("hold")
        if v is not None:
            h = float(v)
            hold = min(max(h, 0.0), 120.0) if h == h else 0.0
        v = params.get("at")
        if v is not None and v.isdigit():
            at = int(v)
    except (ValueError, TypeError, AttributeError):
        return 0.0, None
    return hold, at


def _drop(query) -> None:
    with contextlib.suppress(Exception):
        query.drop()


class WorldView:
    """Rerun logging of the world (``misc_mapstore.viz``, entity paths there): the plan and the
    blueprint at the start; then, at most 5 frames/s (a Throttle; ``on_tick`` costs a clock read
    otherwise) and once more, forced, at the end: the shared map through a realtime MapClient replica
    (no writer; synced with the store before the final frame), each robot's disc, heading, phase label,
    target cell and trajectory (every cell of its path, as corners: a throttled frame cuts no corner),
    the run's events (the recorder's, planner events included) and the scalars (coverage, repetition,
    moves per robot).  The agents log their own GATE cells, route goal and phase changes."""

    def __init__(self, viz, session, keys: Keys, plan: FloorPlan) -> None:
        from misc_mapstore.replica_sync import MapClient
        from misc_mapstore.viz import Throttle
        from misc_world import viz_run  # noqa: F401 - imported here (setup thread), used per frame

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
        from misc_world.viz_run import event_text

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

        from misc_mapstore.viz import robot_colour
        from misc_world.viz_run import trajectory_points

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
            from misc_mapstore.viz import Viz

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


# ---------------------------------------------------------------------------------------- main


def build_engine(plan: FloorPlan, name: str):
    if name == "grid":
        from misc_world.gridworld import GridWorld

        return GridWorld(plan)
    from misc_world.physics import PhysicsWorld

    return PhysicsWorld(plan)


def _parse_starts(items) -> dict[str, Cell]:
    from misc_world.starts import parse_start

    out: dict[str, Cell] = {}
    for s in items or ():
        rid, cell = parse_start(s) if isinstance(s, str) else s  # misc-world's parser gives pairs already
        out[str(rid)] = (int(cell[0]), int(cell[1]))
    return out


def run_main(args) -> int:
    """``misc-world run``: exit 0 when coverage is complete, 1 otherwise, 2 on bad input."""
    from misc_mapstore.zenoh_cfg import config_from_args
    from misc_world.floorplan import MapError, load

    logging.basicConfig(level=getattr(args, "log_level", None) or "INFO",
                        format="%(asctime)s world %(levelname)s %(message)s")
    try:
        plan = load(args.map, getattr(args, "robot_diameter", None))
        starts = _parse_starts(getattr(args, "start", None))
        for rid, cell in starts.items():
            if not plan.is_free(cell):
                raise ValueError(f"--start {rid}={cell[0]},{cell[1]}: cell is blocked or outside the map")
        opts = WorldOptions(
            run=getattr(args, "run", None) or "misc",
            clock=getattr(args, "clock", None) or "lockstep",
            rtf=float(getattr(args, "rtf", None) or 1.0),
            deadline=float(getattr(args, "deadline", None) or 2.0),
            max_ticks=int(args.max_ticks) if getattr(args, "max_ticks", None) else None,
            robots=int(getattr(args, "robots", 1) if getattr(args, "robots", None) is not None else 1),
            report=getattr(args, "report", None),
            starts=starts,
            seed=int(getattr(args, "seed", 0) or 0),
            linger=float(getattr(args, "linger", 2.0) or 0.0),
            rejoin_grace=max(0.0, float(getattr(args, "rejoin_grace", 0.0) or 0.0)),
        )
        Keys(opts.run)
        engine_name = getattr(args, "engine", None) or "physics"
        mode = getattr(args, "mode", None) or ("client" if getattr(args, "connect", None) else "peer")
        if getattr(args, "listen", None) and not getattr(args, "connect", None) and not getattr(args, "mode", None):
            mode = "router"
        opts.client_mode = mode == "client"
        conf = config_from_args(args, default_mode=mode)
    except (MapError, ValueError) as e:
        print(f"misc-world: {e}")
        return 2
    engine = build_engine(plan, engine_name)
    recorder = RunRecorder(plan, map_name=str(args.map), engine=engine_name, clock=opts.clock, seed=opts.seed,
                           policy=getattr(args, "policy", None) or "rejoin")
    core = WorldCore(plan, engine, recorder)
    session = _open_retry(conf, 20.0)
    from misc_mapstore.viz_lite import has_viewer_options

    # Rerun is imported only with a viewer option, and then in the background (WorldRerun)
    view = WorldRerun(args, session, Keys(opts.run), plan, opts.run) if has_viewer_options(args) else None
    node = WorldNode(session, plan, core, opts, on_tick=view)

    def _stop(signum, frame):  # noqa: ARG001
        node.stop_event.set()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        node.declare()
        rep = node.run()
        if view is not None:
            view(node, force=True)
    finally:
        node.close()
        if view is not None:
            view.close()
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0 if rep.get("complete") else 1


def _open_retry(conf, timeout: float) -> zenoh.Session:
    """Open a session, retrying while the router is not up yet (bounded)."""
    end = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(conf)
        except Exception as e:  # noqa: BLE001 - zenoh raises ZError
            if time.monotonic() > end:
                raise RuntimeError(f"cannot open zenoh session: {e}") from None
            time.sleep(0.2)
