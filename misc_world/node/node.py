"""The Zenoh world process (``misc-world run``): a thin shell around :class:`misc_world.core.world.WorldCore`.

What it does on the wire (keys from ``misc_mapstore.protocol.keys``, run ``R``):

- liveliness token ``misc/R/world``;
- spawn requests and robots' liveliness: :mod:`misc_world.node.membership` (rejoin included);
- the clock, lockstep or realtime: :mod:`misc_world.node.clocks` (each tick through
  :func:`misc_world.core.world.run_tick`);
- ``ActionMsg`` on ``misc/R/robot/*/action``: checked (key, tick, delta sequence) and kept for the
  clock; ``Observation`` on ``misc/R/robot/<id>/obs`` and the ``Tick`` on ``misc/R/tick``;
- ``Progress`` as JSON on ``misc/R/progress`` at least once a second, and a queryable there answering
  it; a progress line in the log at least every 10 s;
- the report JSON (``misc-report/1``) put on ``misc/R/report`` (a few times) and answered by a queryable
  on the same key (during the run: the report so far, ``"final": false``), and written to
  ``--report FILE``;
- control on ``misc/R/ctl``: :mod:`misc_world.node.control`.

Every put and reply carries its Zenoh encoding (``application/msgpack;<schema>/1``, ``application/json``)
and every reply comes from the key it answers for, never the query's wildcard.

The run ends when coverage is complete and every robot has ended (or the grace after coverage is
over), at ``--max-ticks``, or when no robot is live.  Anything malformed on a world key is dropped and
counted (``rejected`` in the status and the report), never a crash; exploring queries (wildcards, gets
without a payload) are answered or ignored, never counted.  SIGINT/SIGTERM end
the run cleanly (report of what happened so far).  All state is touched by the thread running
:meth:`WorldNode.run`; Zenoh callbacks only queue what arrived.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol import jsonview
from misc_mapstore.protocol.cells import robot_order
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.protocol.messages import Action, ActionMsg, Observation, Progress, Status, Tick
from misc_mapstore.zenoh_cfg import drop_query, put_declared
from misc_world.core.world import TICK_SECONDS, RobotAction, WorldCore
from misc_world.floorplan.plan import FloorPlan
from misc_world.node import clocks
from misc_world.node.clocks import RESEND_S
from misc_world.node.control import Control
from misc_world.node.membership import Membership
from misc_world.node.options import WorldOptions

log = logging.getLogger("misc.world")

PROGRESS_S = 0.5  # progress at least this often
ENC_JSON = zenoh.Encoding(jsonview.JSON)
ENC_OBS = zenoh.Encoding(f"{jsonview.MSGPACK};{wire.schema_of(Observation)}/{wire.VERSION}")
ENC_TICK = zenoh.Encoding(f"{jsonview.MSGPACK};{wire.schema_of(Tick)}/{wire.VERSION}")
QUERY_KINDS = ("spawn", "ctl", "report", "progress")
PROGRESS_LOG_S = 10.0  # a progress line in the log (stdout, the journal) at least this often
REPORT_PUTS = 3
MAX_MSG_BYTES = 1 << 20
LINK_CHECK_S = 0.05  # connected() asks Zenoh at most this often
ROUTER_PROBE_S = 1.0  # deadline_may_blame(): at most this long for the router's answer


def known_coverage(covered: int, coverable: int) -> float | None:
    """Covered over coverable cells; None while no coverable cell is known (no robot has joined yet)."""
    return round(covered / coverable, 6) if coverable else None


def progress_line(started: bool, tick: int, covered: int, coverable: int, live, failed, expected: int = 0) -> str:
    """The world's periodic log line: tick, coverage, live and failed robots; before the start, how many
    of the ``expected`` robots (``--robots K``; 0: the first one starts the run) have joined."""
    if not started:
        want = f"{len(live)} of {expected} in" if expected > 0 else "the first starts the run"
        return f"progress: waiting for robots to join: {want} (live {len(live)}: {' '.join(live) or '-'})"
    cov = known_coverage(covered, coverable)
    pct = "-" if cov is None else f"{100 * cov:.1f}%"
    return (f"progress: tick {tick}, coverage {pct} ({covered}/{coverable} cells), live {len(live)}: "
            f"{' '.join(live) or '-'}, failed {len(failed)}: {' '.join(failed) or '-'}")


class WorldNode(Membership, Control):
    """The world's Zenoh shell: the wiring, the wire's checks and the report; membership and control
    are its mixins, the clocks drive it.  All state is touched by the thread running :meth:`run` only;
    Zenoh callbacks just queue what arrived."""

    def __init__(self, session: zenoh.Session, plan: FloorPlan, core: WorldCore, opts: WorldOptions,
                 *, on_tick: Callable[[WorldNode], None] | None = None) -> None:
        self.session = session
        self.plan = plan
        self.core = core
        self.opts = opts
        self.keys = Keys(opts.run)
        # the Zenoh callbacks' queue (an action per robot per tick): SimpleQueue, as in the agent
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.stop_event = threading.Event()
        self.rejected = 0
        self.rejected_why: dict[str, int] = {}
        self._refused_said: set[str] = set()  # robots whose refused action was logged (once each)
        self.started = False
        self.finished = False
        self.report: dict | None = None
        self.t_start = time.monotonic()
        self.max_ticks: int | None = opts.max_ticks  # the derived default once the run starts, if none given
        self.expect: dict[str, int] = {}  # robot -> tick of the last observation sent to it
        self.obs_sent_at: dict[str, float] = {}
        self.obs_new_at: dict[str, float] = {}  # when each robot's latest observation was first sent (not re-sent)
        self.last_obs: dict[str, bytes] = {}
        self.acted: set[str] = set()  # robots that sent at least one action
        self.acted_at: dict[str, float] = {}  # when each robot's last action arrived (monotonic)
        self.joined_at: dict[str, float] = {}  # when each robot got (back) its body
        self.pending: dict[str, ActionMsg] = {}  # robot -> action for expect[robot]
        # deltas that came with actions (robot -> seq -> cells), relayed in the next tick's Tick
        self._incoming: dict[str, dict[int, tuple]] = {}
        self._relay: dict[str, tuple] = {}
        self._relay_tick = -1
        self._last_progress = 0.0
        self._last_progress_log = time.monotonic()
        self._on_tick = on_tick
        self._entities: list = []
        self._pubs: dict[str, zenoh.Publisher] = {}  # the per-tick keys' publishers, declared once each
        self._saw_router = False  # a peer linked to a router once watches that link from then on
        self._link_up, self._link_at = False, -LINK_CHECK_S  # connected(): the last answer, and when
        self._router_stalled = False  # deadline_may_blame(): the router did not answer the last probe
        self._silent_checked: float | None = None  # realtime clock: when fail_silent last ran
        self._blame_ok_since: float | None = None  # realtime clock: the router answers since (robots silent)
        self._token = None
        self.init_membership()
        self.init_control()

    # -- wiring --------------------------------------------------------------------------------

    def other_world(self) -> str | None:
        """The key of another world's liveliness token on this run, if one is up (issue 11 item 8)."""
        try:
            for r in self.session.liveliness().get(self.keys.world_token, timeout=1.0):
                if r.ok is not None:
                    return str(r.ok.key_expr)
        except Exception:  # noqa: BLE001 - no answer: nobody to clash with
            return None
        return None

    def token_up(self, rid: str) -> bool:
        """Robot ``rid``'s liveliness token is up (the subscriber's view, else asked at the router)."""
        if rid in self.tokens:
            return True
        try:
            return any(r.ok is not None for r in
                       self.session.liveliness().get(self.keys.robot_token(rid), timeout=1.0))
        except Exception:  # noqa: BLE001
            return False

    def declare(self) -> None:
        k = self.keys
        s = self.session
        put = self.inbox.put
        self._entities = [
            s.declare_subscriber(k.all_robots("action"), lambda smp: put(("action", smp))),
            s.liveliness().declare_subscriber(k.robot_tokens, lambda smp: put(("live", smp)), history=True),
            s.declare_queryable(k.all_robots("spawn"), lambda q: put(("spawn", q))),
            s.declare_queryable(k.ctl, lambda q: put(("ctl", q))),
            s.declare_queryable(k.report, lambda q: put(("report", q))),
            s.declare_queryable(k.progress, lambda q: put(("progress", q))),
        ]
        # last: whoever sees the world's token finds its queryables declared
        self._token = s.liveliness().declare_token(k.world_token)

    def close(self) -> None:
        for e in [*self._entities, *self._pubs.values()]:
            with contextlib.suppress(Exception):
                e.undeclare()
        self._entities, self._pubs = [], {}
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
            if kind in QUERY_KINDS:
                drop_query(item)

    # -- helpers -------------------------------------------------------------------------------

    def reject(self, why: str) -> None:
        self.rejected += 1
        self.rejected_why[why] = self.rejected_why.get(why, 0) + 1
        log.debug("rejected: %s", why)

    def watches_router(self) -> bool:
        """Whether our session reaches the store through a router whose link may go down: client mode,
        or a peer that has been linked to a router (misc-sim's direct links: the world a peer that
        listens for the agents and connects to the store's router).  A peer that never saw a router
        (peers only) is always connected."""
        return self.opts.client_mode or self._saw_router

    def connected(self) -> bool:
        """Our router link is up (``watches_router``; otherwise always).  Asked of Zenoh at most every
        ``LINK_CHECK_S``: the lockstep loop asks several times a tick, each ask costs tens of
        microseconds, and a link that went down is noticed that much later at most."""
        if self.opts.mode == "router":
            return True
        now = time.monotonic()
        if now - self._link_at < LINK_CHECK_S:
            return self._link_up
        try:
            up = bool(self.session.info.routers_zid())
        except Exception:  # noqa: BLE001
            up = False
        self._saw_router = self._saw_router or up
        if not up and not self.watches_router():
            up = True  # peers only
        self._link_up, self._link_at = up, now
        return up

    def deadline_may_blame(self) -> bool:
        """Before the deadline fails a silent robot: does our router answer at all?  A frozen router
        (SIGSTOP, a host that hangs) keeps our link up for its whole lease (10 s) and holds every robot's
        actions: the deadline failed them all and the run ended incomplete.  A liveliness get of the
        run's top-level tokens (the store's; not the robots', which our own session would answer), or its
        end before the timeout, tells: no answer, nobody is blamed; the first answer after that, nobody
        either, and the robots get a whole deadline from then (their observations go out again), as
        after a link cut."""
        if not self.watches_router():
            return True
        own = self.keys.world_token
        timeout = min(max(self.opts.deadline / 2, 0.5), ROUTER_PROBE_S)
        answered = False
        t0 = time.monotonic()
        try:
            for reply in self.session.liveliness().get(f"{self.keys.root}/*", timeout=timeout):
                if reply.ok is not None and str(reply.ok.key_expr) != own:
                    answered = True
                    break
        except Exception:  # noqa: BLE001 - a closing session: judge as before
            return True
        # no token but the query's end well before its timeout: a router that answers (a store that is
        # not the router may be down); a frozen one sends nothing, and the get runs into its timeout
        answered = answered or time.monotonic() - t0 < 0.8 * timeout
        if not answered:
            if not self._router_stalled:
                log.info("the router does not answer (tick %d): nobody is blamed until it does", self.core.tick)
            self._router_stalled = True
            return False
        if self._router_stalled:
            self._router_stalled = False
            log.info("the router answers again (tick %d); the robots get a whole deadline from now", self.core.tick)
            self._connected_since = time.monotonic()
            self.obs_sent_at = {r: 0.0 for r in self.obs_sent_at}
            return False
        return True

    def own_stall(self, gap: float) -> None:
        """The clock loop found itself held up ``gap`` seconds (this process frozen, a host that hung):
        nobody is blamed for it.  Before: on SIGCONT the world failed every robot by the deadline, their
        actions still unread in its own queue, and the run ended incomplete."""
        log.info("the world was held up %.1f s at tick %d: nobody is blamed for it", gap, self.core.tick)
        self.obs_sent_at = {r: 0.0 for r in self.obs_sent_at}

    def _routers(self) -> tuple:
        try:
            return tuple(str(z) for z in self.session.info.routers_zid())
        except Exception:  # noqa: BLE001
            return ()

    def _put(self, key: str, payload: bytes, block: bool = True, encoding: zenoh.Encoding | None = None) -> None:
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        try:
            self.session.put(key, payload, congestion_control=cc, encoding=encoding)
        except Exception as e:  # noqa: BLE001 - a closing session must not crash the loop
            log.warning("put %s failed: %s", key, e)

    def _publish(self, key: str, payload: bytes, encoding: zenoh.Encoding) -> None:
        """Put on one of the keys of every tick (a robot's observation, the Tick) through a publisher
        declared once for that key.  Congestion control BLOCK, as :meth:`_put`."""
        try:
            put_declared(self.session, self._pubs, key, payload, encoding=encoding,
                         congestion_control=zenoh.CongestionControl.BLOCK)
        except Exception as e:  # noqa: BLE001 - a closing session must not crash the loop
            log.warning("put %s failed: %s", key, e)

    def publish_obs(self, robot: str) -> None:
        obs = self.core.observation(robot)
        self.expect[robot] = obs.tick
        self.last_obs[robot] = wire.encode(obs)
        self.resend_obs(robot)
        self.obs_new_at[robot] = self.obs_sent_at[robot]

    def resend_obs(self, robot: str) -> None:
        self.obs_sent_at[robot] = time.monotonic()
        self._publish(self.keys.obs(robot), self.last_obs[robot], ENC_OBS)

    def publish_tick(self, done: bool = False) -> None:
        """Put the Tick of the current tick, relaying every robot's deltas that came in with its actions
        since the previous tick's Tick (a Tick sent again for a late robot relays the same ones)."""
        t = self.core.tick
        if t != self._relay_tick:
            self._relay_tick = t
            self._relay = {r: tuple(sorted(d.items())) for r, d in self._incoming.items()}
            self._incoming = {}
        self._publish(self.keys.tick, wire.encode(self.core.tick_message(done=done, relay=self._relay)), ENC_TICK)

    def progress(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_progress < PROGRESS_S:
            return
        self._last_progress = now
        rec = self.core.recorder
        self._put(self.keys.progress, jsonview.encode_json(self.progress_message()), block=False, encoding=ENC_JSON)
        if force or now - self._last_progress_log >= PROGRESS_LOG_S:
            self._last_progress_log = now
            log.info("%s", progress_line(self.started, self.core.tick, rec.covered_count, rec.coverable_count,
                                         self.core.live(), self.core.failed(), self.opts.robots))

    def progress_message(self) -> Progress:
        rec = self.core.recorder
        return Progress(self.core.tick, self.core.tick * TICK_SECONDS, rec.covered_count, rec.coverable_count,
                        tuple(self.core.live()), tuple(self.core.failed()), rec.total_moves, self.finished)

    def status(self) -> dict:
        rec = self.core.recorder
        return {
            "ok": True, "run": self.opts.run, "tick": self.core.tick, "started": self.started,
            "finished": self.finished, "clock": self.opts.clock,
            "live": self.core.live(), "failed": self.core.failed(),
            "lost": sorted(self.core.held, key=robot_order), "rejoin_grace": self.opts.rejoin_grace,
            "robots": {r: self.core.slots[r].status for r in sorted(self.core.slots, key=robot_order)},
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
            elif kind == "progress":
                self.on_progress_query(item)
        except Exception as e:  # noqa: BLE001 - nothing from the wire may crash the world
            self.reject(f"{kind}: {type(e).__name__}")
            log.exception("error handling %s", kind)
            if kind in QUERY_KINDS:
                drop_query(item)

    def on_action(self, sample) -> None:
        key_robot = self.keys.robot_of(str(sample.key_expr))
        payload = sample.payload.to_bytes()
        if len(payload) > MAX_MSG_BYTES:
            self.reject("action: oversized")
            return
        try:
            msg = wire.decode(payload, ActionMsg, rows=self.plan.rows, cols=self.plan.cols)
        except wire.WireError as e:
            self.reject("action: malformed")
            slot = self.core.slots.get(key_robot) if key_robot is not None else None
            if slot is not None and key_robot not in self._refused_said:
                # said once per robot: an agent whose actions this world cannot read (another version, a
                # limit it goes over) otherwise only missed its deadline, with no word of why (QA session 14)
                self._refused_said.add(key_robot)
                log.warning("robot %s: an action on its key was refused (%s); the world waits for one it can "
                            "read until the robot's deadline", key_robot, str(e)[:200])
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
        self.acted_at[msg.robot] = time.monotonic()
        if msg.cells and msg.delta_seq > slot.delta_seq:
            self._incoming.setdefault(msg.robot, {})[msg.delta_seq] = msg.cells

    def on_report_query(self, query) -> None:
        """The report, JSON: the final one once the run is over, else the report so far (``final``
        false), whatever the payload."""
        try:
            rep = self.report if self.report is not None else self.report_so_far()
            query.reply(self.keys.report, json.dumps(rep).encode(), encoding=ENC_JSON)
        finally:
            drop_query(query)

    def on_progress_query(self, query) -> None:
        try:
            query.reply(self.keys.progress, jsonview.encode_json(self.progress_message()), encoding=ENC_JSON)
        finally:
            drop_query(query)

    def _world_fields(self, rep: dict) -> None:
        """The fields only the world's report has: rejected messages, the run id and, for the physics
        world, its jams and unsettled ticks (``physics``: ``metrics.physics_note``)."""
        rep["rejected_messages"] = self.rejected
        rep["run"] = self.opts.run
        stats = getattr(self.core.engine, "stats", None)
        if hasattr(stats, "figures"):
            rep["physics"] = stats.figures()

    def report_so_far(self) -> dict:
        rep = self.core.recorder.report(time.monotonic() - self.t_start)
        self._world_fields(rep)
        rep["final"] = False
        return rep

    # -- the run -------------------------------------------------------------------------------

    def run(self) -> dict:
        """Wait for the robots, run the clock until the run is over, publish the report."""
        clocks.wait_for_start(self)
        if self.started:
            clocks.CLOCKS[self.opts.clock](self)
        # stopped (SIGINT/SIGTERM) before the run was over: the report says so and is not complete
        limit = self.max_ticks if self.max_ticks is not None else self.core.recorder.default_max_ticks()
        interrupted = self.stop_event.is_set() and not (self.started and self.core.over(limit))
        return self.finish(interrupted=interrupted)

    def take_actions(self) -> dict[str, RobotAction]:
        """The pending action of every live robot, as the core takes it (the pending set is emptied)."""
        live = set(self.core.live())
        msgs = {r: m for r, m in self.pending.items() if r in live}
        self.pending = {}
        return {r: RobotAction(Action(m.action), m.announce, m.delta_seq, fallback=m.fallback, events=m.events)
                for r, m in msgs.items()}

    def stepped(self) -> None:
        """After each step: the ``on_tick`` hook (Rerun)."""
        if self._on_tick is not None:
            self._on_tick(self)

    def finish(self, interrupted: bool = False) -> dict:
        self.finished = True
        core = self.core
        self.publish_tick(done=True)
        # a robot added by misc-ctl (reserved, or scheduled with ?at=) whose agent never asked for its body
        # before the run ended: said in the report rather than left out without a word
        from misc_world.core.metrics import never_reached

        for rid in sorted(set(self.reserved) | set(self.add_at), key=robot_order):
            if rid not in core.slots:
                at = self.add_at.get(rid, (core.tick, 0.0, None))[0]
                core.recorder.event(core.tick, "add-never-joined", rid, reason=never_reached(at, core.tick)
                                    if at > core.tick else
                                    "added by control; its agent did not ask for a body before the run ended")
        rep = core.recorder.report(time.monotonic() - self.t_start, interrupted=interrupted)
        self._world_fields(rep)
        limit = self.max_ticks if self.max_ticks is not None else core.recorder.default_max_ticks()
        rep["max_ticks"] = limit
        rep["stopped_at_max_ticks"] = core.tick >= limit and not rep["complete"]
        if rep["stopped_at_max_ticks"]:
            from misc_world.core.metrics import max_ticks_line

            log.warning("%s", max_ticks_line(None, rep, limit, self.opts.max_ticks is None))
        rep["final"] = True
        self.report = rep
        if self.opts.report:
            p = Path(self.opts.report)
            try:
                p.parent.mkdir(parents=True, exist_ok=True)
                p.write_text(json.dumps(rep, indent=1) + "\n")
            except OSError as e:  # the report is still put on misc/R/report
                log.error("cannot write --report %s: %s", p, e.strerror or e)
        data = json.dumps(rep).encode()
        self.progress(force=True)
        end = time.monotonic() + self.opts.linger
        for i in range(REPORT_PUTS):
            self._put(self.keys.report, data, encoding=ENC_JSON)
            self.pump(0.2 if i < REPORT_PUTS - 1 else 0.0)
        last_done = time.monotonic()
        while not self.stop_event.is_set() and time.monotonic() < end:
            self.pump(0.1)
            if time.monotonic() - last_done >= RESEND_S:  # for a robot whose link comes back just now
                last_done = time.monotonic()
                self.publish_tick(done=True)
        if interrupted:
            # said as such (before: 'run R ended at tick 17: 35/1119 cells, complete=False', as if the run
            # had come to an end of its own; only the report said 'interrupted')
            why = getattr(self.stop_event, "signal_name", None) or "a signal"
            if self.started:
                log.warning("run %s stopped (%s) at tick %d, before it was over: %d/%d cells covered, incomplete",
                            self.opts.run, why, core.tick, rep["covered_cells"], rep["coverable_cells"])
            else:
                log.warning("run %s stopped (%s) before it started (%d of %d robots had joined)", self.opts.run,
                            why, len(core.slots), self.opts.robots)
        else:
            log.info("run %s ended at tick %d: %d/%d cells, complete=%s", self.opts.run, core.tick,
                     rep["covered_cells"], rep["coverable_cells"], rep["complete"])
        from misc_world.core.metrics import physics_note

        if note := physics_note(rep.get("physics")):
            log.warning("%s", note)
        return rep
