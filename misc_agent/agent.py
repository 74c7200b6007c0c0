"""misc-agent: one robot's process.  The MISC planner (``misc_agent.planner``) behind Zenoh.

``misc-agent --connect ENDPOINT --robot ID [--start ROW,COL] [--run R] [--policy rejoin|paper]``

1. opens a Zenoh session with a short transport lease (about 1 s: a frozen robot is noticed) and
   declares the liveliness token ``misc/R/robot/ID``;
2. subscribes to its observations (``misc/R/robot/ID/obs``) and the clock (``misc/R/tick``), then asks
   the world for a body (``misc/R/robot/ID/spawn``, retried until the world answers, bounded);
3. embeds a map replica (``misc_mapstore.replica.MapClient``: snapshot sync, then deltas);
4. per observation of tick ``t``: waits for the Tick ``t``, applies the map deltas up to the Tick's
   per-robot ``delta_seq`` (so it plans on exactly the map every other robot plans on: reproducible
   bit for bit), calls ``Planner.step``, numbers its writes as the next delta (if any) and puts the
   ``ActionMsg``, which carries the delta's cells (the world relays the delta in its next Tick, where
   the store takes it: one message a tick; the delta key only for deltas the store lacks, at a
   re-sync), and its GATE
   cells when they change;
5. after a lost router link it re-syncs both ways (``MapClient.sync``: pulls the deltas it missed,
   pushes its own the store lacks);
6. when a Tick names this robot failed (its link was down longer than the lease, or it was silent
   past the deadline), it re-syncs both ways and asks the world for its body again (the spawn
   request): a world with ``--rejoin-grace`` revives it at its body's cell and the agent resumes
   planning from its planner state; a refusal (killed, grace over, no grace) ends it with status 4;
7. ``--dump-map FILE``: on the way out, after a last two-way sync with the store and after taking in
   every delta the store holds (an agent that stopped early first waits for the end of the run),
   writes its replica as a ``misc-snapshot`` message (msgpack, ``wire.decode(data, Snapshot)``:
   grid bytes and version vector) to FILE.

Exit status: 0 when the planner ends (done/stopped), the run ends, or on SIGINT/SIGTERM; 3 when the
world never answers (or had not yet seen this robot's liveliness token), or the world went away (its
token gone 10 s, or nothing from it for ``--idle-timeout``): starting again may help; 4 when the world
refused the body (the run is over, the id is taken, the cell is blocked or reserved) or failed this
robot (killed, missed the deadline, not let back in): starting again does not (the systemd unit does
not); 2 on bad arguments (a --listen port in use too).
Every Zenoh entity and the session are closed on the way out.
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import signal
import sys
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable

import zenoh

from misc_agent.planner import Planner
from misc_mapstore.cli_args import OneLineParser, cell, log_level, outputs_error, positive_float
from misc_mapstore.lifeline import follow_parent, stop_on_signals
from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.cells import Cell, robot_order
from misc_mapstore.protocol.keys import RUN_ID_RULE, Keys, valid_run_id
from misc_mapstore.protocol.lattice import WRITER_ID_RULE, Snapshot, valid_writer_id
from misc_mapstore.protocol.messages import (
    KILLED_BY_OPERATOR,
    Action,
    ActionMsg,
    Gates,
    Observation,
    SpawnReply,
    SpawnRequest,
    SyncReply,
    SyncRequest,
    Tick,
)
from misc_mapstore.viz.options import AgentChanges, add_viewer_args, has_viewer_options
from misc_mapstore.zenoh_cfg import (
    ROBOT_LEASE_MS,
    ListenError,
    add_zenoh_args,
    config_from_args,
    default_connect,
    linked,
    open_retry,
    put_declared,
    token_runs,
    waiting_for_router,
)

log = logging.getLogger("misc.agent")

EXIT_OK, EXIT_BAD_ARGS, EXIT_NO_WORLD, EXIT_FAILED = 0, 2, 3, 4
_TOKEN_NOT_SEEN = "holds no liveliness token"  # the world's refusal while our token is still on its way
WORLD_GONE_S = 10.0  # the world's liveliness token gone this long (with our link up): give up
APPLY_GIVE_UP_S = 10.0  # ... and after this long plan anyway (logged)
DUPLICATE_WAIT_S = 3.0  # another process holds our robot's token: wait this long for it to go (a crash)
LINK_CHECK_S = 0.05  # the router link's state asked of Zenoh at most this often
SPAWN_SILENCE_S = 2.0  # no world has answered the spawn request this long: say so once (the wait goes on)
REJOIN_TIMEOUT_S = 10.0  # asking the world to rejoin: give up (exit 3) when it does not answer this long


class Agent:
    def __init__(self, session: zenoh.Session, keys: Keys, robot: str, *, start: Cell | None,
                 policy: str, spawn_timeout: float = 30.0, idle_timeout: float = 120.0) -> None:
        self.session = session
        self.keys = keys
        self.robot = robot
        self.want_start = start
        self.policy = policy
        self.spawn_timeout = spawn_timeout
        self.idle_timeout = idle_timeout
        self.stop_event = threading.Event()
        # what the Zenoh callbacks hand the main thread: a SimpleQueue (C, one lock) hands a message over in
        # about half the time and CPU of a queue.Queue (Python, a condition per side), twice every tick
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        # observations as the callback took them (``_on_obs``): held without waking the main thread
        # while it waits for a Tick (``_obs_wake`` false), which then wakes it once for both; queued as
        # a wake-up too when it waits for an observation (a Tick not acted on yet)
        self._obs_held: deque[bytes] = deque()
        self._obs_wake = True
        self.rejected = 0
        self.ticks: dict[int, Tick] = {}
        self.latest_tick = -1
        self.obs_by_tick: dict[int, Observation] = {}  # observations not acted on yet
        self.last_acted = -1
        self.last_action: bytes | None = None
        self.last_gates: tuple = ()
        self.rows = self.cols = 0
        self.client = None
        self.planner: Planner | None = None
        self.body: tuple[Cell, int] = ((0, 0), 0)
        self._entities: list = []
        self._pubs: dict[str, zenoh.Publisher] = {}  # action and gates keys: a publisher declared once each
        self._token = None
        self._heard = time.monotonic()
        self._linked = True
        self._saw_router = False  # _check_link: once linked to a router, the link that counts
        self._unlinked_at: float | None = None  # our router link went down then (None: it is up)
        self._link_checked_at = -LINK_CHECK_S
        self._world_gone_at: float | None = None
        self._world_up = False  # the world's liveliness token is up
        self.ended_status: str | None = None
        self.run_over = False  # the world said the run is over (Tick done)
        self.rejoined_tick = -1  # tick of the last rejoin: Ticks before it that name us failed are stale
        self.rejoins = 0
        self._failed_before: frozenset[str] = frozenset()
        self._roster_key: tuple | None = None  # the Tick's robot ids and live list that _roster_val is for
        self._roster_val: tuple[tuple[str, ...], frozenset[str]] = ((), frozenset())
        self.view: AgentChanges | None = None  # Rerun: the planner's changes, when a viewer option is given

    # -- wiring ------------------------------------------------------------------------------------

    def token_held(self, wait: float, stop: threading.Event | None = None) -> bool:
        """Another process holds this robot's liveliness token (a live agent for the same id), and it
        did not go within ``wait`` seconds (a crashed predecessor's token goes within its lease)."""
        key = self.keys.robot_token(self.robot)
        end = time.monotonic() + wait
        while True:
            try:
                held = any(r.ok is not None for r in self.session.liveliness().get(key, timeout=1.0))
            except Exception:  # noqa: BLE001 - no answer: nobody to clash with
                held = False
            if not held:
                return False
            if time.monotonic() >= end or (stop is not None and stop.is_set()):
                return True
            time.sleep(0.25)

    def declare(self) -> None:
        k, s, me, put = self.keys, self.session, self.robot, self.inbox.put
        self._entities.append(s.declare_subscriber(k.obs(me), self._on_obs))
        self._entities.append(s.declare_subscriber(k.tick, lambda smp: put(("tick", smp.payload.to_bytes()))))
        self._entities.append(s.liveliness().declare_subscriber(
            k.world_token, lambda smp: put(("world", smp.kind == zenoh.SampleKind.PUT)), history=True))
        self._token = s.liveliness().declare_token(k.robot_token(me))

    def _on_obs(self, smp: zenoh.Sample) -> None:
        """An observation: held for the main thread, woken only when it waits for one (``_obs_wake``,
        read after the append: the main thread sets it before it looks at what is held, then waits)."""
        self._obs_held.append(smp.payload.to_bytes())
        if self._obs_wake:
            self.inbox.put(("obs", None))

    def _held_obs(self) -> int | None:
        """Take in every observation the callback held (``receive``), oldest first."""
        held = self._obs_held
        while held:
            rc = self.receive("obs", held.popleft())
            if rc is not None:
                return rc
        return None

    def close(self) -> None:
        if self.client is not None:
            try:
                self.client.close()
            except Exception:  # noqa: BLE001 - closing anyway
                log.debug("map client close failed", exc_info=True)
            self.client = None
        for e in [*self._entities, *self._pubs.values(), self._token]:
            if e is None:
                continue
            try:
                e.undeclare()
            except Exception:  # noqa: BLE001
                log.debug("undeclare failed", exc_info=True)
        self._entities, self._pubs, self._token = [], {}, None

    # -- spawn -------------------------------------------------------------------------------------

    def spawn(self, timeout: float | None = None, *, rejoin: bool = False,
              waiting: Callable[[], None] | None = None) -> SpawnReply | None:
        """The world's answer to our body request, asked for again until ``timeout`` (--spawn-timeout); None
        when no world answered.  ``waiting`` is called once when none has answered for SPAWN_SILENCE_S."""
        start = None if rejoin else self.want_start  # a rejoin takes the body where it is
        req = wire.encode(SpawnRequest(self.robot, start, uuid.uuid4().hex[:16]))
        t0 = time.monotonic()
        end = t0 + (self.spawn_timeout if timeout is None else timeout)
        while not self.stop_event.is_set() and time.monotonic() < end:
            if waiting is not None and time.monotonic() - t0 >= SPAWN_SILENCE_S:
                waiting()
                waiting = None
            try:
                replies = list(self.session.get(self.keys.spawn(self.robot), payload=req, timeout=2.0,
                                                encoding=_ENC_SPAWN))
            except Exception as e:  # noqa: BLE001 - not connected yet
                log.debug("spawn query failed: %s", e)
                replies = []
            for r in replies:
                if r.ok is None:
                    continue
                try:
                    rep = wire.decode(r.ok.payload.to_bytes(), SpawnReply)
                except wire.WireError:
                    self.rejected += 1
                    continue
                if rep.robot == self.robot:
                    waiting = None  # a world answers: nothing to say about its silence
                    if not rep.ok and _TOKEN_NOT_SEEN in rep.reason and time.monotonic() < end:
                        break  # our token has not reached the world yet (a loaded machine): ask again
                    return rep
            self.stop_event.wait(0.3)
        return None

    # -- the loop ----------------------------------------------------------------------------------

    def start(self, rep: SpawnReply) -> None:
        from misc_mapstore.replica import MapClient

        self.rows, self.cols = rep.rows, rep.cols
        # Ticks up to the body's tick that name this robot failed are from before it had the body (a restarted
        # agent taking back a lost robot's body: the clock ran on without it); before, the first of them, in
        # flight when the body came, read as a new failure: a false warning and a second body request
        self.rejoined_tick = rep.tick
        # no subscription to every robot's deltas: the Tick relays them (``_take_relayed``)
        self.client = MapClient(self.session, self.keys, rep.rows, rep.cols, writer=self.robot, ordered=True,
                                subscribe=False)
        self.client.sync()
        self.planner = Planner(self.robot, rep.rows, rep.cols, start=tuple(rep.cell), policy=self.policy)
        self.body = (tuple(rep.cell), rep.heading)  # where the body is: the newest observation's (stopped_line)

    def run(self) -> int:
        while not self.stop_event.is_set():
            # a Tick not acted on yet: an observation would let us act, so it wakes us; else (we acted on
            # the newest Tick) it is held until the next Tick wakes us: one wake-up a tick for both, as
            # the lockstep world puts the observations before the Tick (each clock puts a Tick after them)
            self._obs_wake = self.latest_tick > self.last_acted
            if self._obs_held:
                kind = None  # take them at once, without waiting
            else:
                try:
                    kind, data = self.inbox.get(timeout=0.2)
                except queue.Empty:
                    kind = None
            if kind is not None:
                rc = self.receive(kind, data)
                if rc is not None:
                    return rc
                while True:  # drain: act on the newest state
                    try:
                        kind, data = self.inbox.get_nowait()
                    except queue.Empty:
                        break
                    rc = self.receive(kind, data)
                    if rc is not None:
                        return rc
            rc = self._held_obs()
            if rc is not None:
                return rc
            self._check_link()
            rc = self.maybe_act()
            if rc is not None:
                return rc
            gone = self._world_gone_at
            if gone is not None and self._linked and time.monotonic() - gone > WORLD_GONE_S:
                log.error("robot %s: the world's token is gone, giving up", self.robot)
                return EXIT_NO_WORLD
            if self.latest_tick < 0 and self._world_up and self._linked:
                # the run has not started: the world, its token up, sends nothing while it waits for the
                # other robots (--robots K), however long they take to come; before, the agent gave up
                # after --idle-timeout ("nothing from the world") and the run then waited for it too
                self._heard = time.monotonic()
            elif time.monotonic() - self._heard > self.idle_timeout:
                # the router gone (its process killed, never started again) is said as such: before, only
                # "nothing from the world", as if the world were the one that went
                down = self._unlinked_at
                why = "" if down is None else (f"; no link to the router for {time.monotonic() - down:.0f} s "
                                               "(is misc-mapstore, or the router of --connect, still running?)")
                log.error("robot %s: nothing from the world for %.0f s (--idle-timeout)%s, giving up", self.robot,
                          self.idle_timeout, why)
                return EXIT_NO_WORLD
        return EXIT_OK

    def stopped_line(self) -> str:
        """The line an agent stopped by a signal (Ctrl-C, SIGTERM) ends with: the signal and its robot's state."""
        how = getattr(self.stop_event, "signal_name", "SIGINT/SIGTERM")
        p = self.planner
        if p is None:
            return f"robot {self.robot}: stopped ({how}) before the world gave it a body"
        when = f"at tick {self.latest_tick}" if self.latest_tick >= 0 else "before the run started"
        cell, heading = self.body
        return (f"robot {self.robot}: stopped ({how}) {when}: at {list(cell)} heading {heading}, "
                f"phase {self.ended_status or p.phase}")

    def receive(self, kind: str, data) -> int | None:
        if kind == "world":
            back = bool(data) and self._world_gone_at is not None
            self._world_up = bool(data)
            self._world_gone_at = None if data else time.monotonic()
            if back and self.latest_tick < 0 and self.planner is not None:
                return self.respawn()
            return None
        if kind == "obs":
            if data is None:  # a wake-up: the observation is held (``_held_obs``)
                return None
            try:
                obs = wire.decode(data, Observation, rows=self.rows, cols=self.cols)
            except wire.WireError:
                self.rejected += 1
                return None
            if obs.robot != self.robot:
                self.rejected += 1
                return None
            self._heard = time.monotonic()
            if obs.tick > self.last_acted:
                self.obs_by_tick[obs.tick] = obs
                if len(self.obs_by_tick) > 64:  # bounded (forged far-future ticks never match a Tick)
                    del self.obs_by_tick[max(self.obs_by_tick)]
            elif obs.tick == self.last_acted and self.last_action is not None:
                self._put(self.keys.action(self.robot), self.last_action)  # the world missed it
            return None
        try:
            tick = wire.decode(data, Tick, rows=self.rows, cols=self.cols)
        except wire.WireError:
            self.rejected += 1
            return None
        self._heard = time.monotonic()
        self._take_relayed(tick)
        if tick.tick >= self.latest_tick:
            self.latest_tick = tick.tick
        self.ticks[tick.tick] = tick
        for t in [t for t in self.ticks if t < self.latest_tick - 4]:
            del self.ticks[t]
        if tick.done:
            self.run_over = True
            if self.robot in tick.failed and self.ended_status is None:
                log.warning("robot %s: the run is over (tick %d) and the world failed this robot", self.robot,
                            tick.tick)
                return EXIT_FAILED
            log.info("robot %s: run over at tick %d", self.robot, tick.tick)
            return EXIT_OK
        if self.robot in tick.failed:
            if tick.tick <= self.rejoined_tick:
                return None  # a Tick from before we rejoined
            return self.rejoin(tick)
        if self.ended_status is not None and self.robot in tick.robots and self.robot not in tick.live:
            return EXIT_OK  # our STOP was applied
        return None

    def _take_relayed(self, tick: Tick) -> None:
        """The other robots' deltas the Tick relays go into the replica's buffer (applied up to what a
        tick names, as any delta; one missed is fetched from the store)."""
        if self.client is None:
            return
        me = self.robot
        relayed = [(r, seq, cells) for r, tr in tick.robots.items() if r != me for seq, cells in tr.deltas]
        if relayed:  # the Tick was decoded against our grid: ids, cells and states are checked
            self.client.offer_relayed(relayed)

    def respawn(self) -> int | None:
        """A world's token came up after the one that gave us our body went, before the run started: ask it
        for a body (a new world knows nothing of the old one's; the same world, back after a router restart,
        answers a retry with the body it gave).  Found by QA: a world SIGKILLed while it waited for its robots
        and started again left the agents that had a body waiting for ever, and the new world waiting for
        them ('1 of 3 in').  None when it gave us one."""
        log.warning("robot %s: the world's token went before the run started and is up again (a world started "
                    "again, or a router restart): asking it for a body", self.robot)
        rep = self.spawn(timeout=REJOIN_TIMEOUT_S)
        if rep is None:
            if self.stop_event.is_set():
                return EXIT_OK
            log.error("robot %s: no world answered its body request", self.robot)
            return EXIT_NO_WORLD
        if not rep.ok:
            log.error("robot %s: the world refused it a body: %s", self.robot, rep.reason)
            return EXIT_FAILED
        if (rep.rows, rep.cols) != (self.rows, self.cols):
            log.error("robot %s: the world there now has a %d x %d grid, not the %d x %d of the one that gave it "
                      "its body", self.robot, rep.rows, rep.cols, self.rows, self.cols)
            return EXIT_FAILED
        if self.body != (tuple(rep.cell), rep.heading):
            log.info("robot %s has a body at %s heading %d (tick %d), from the world there now", self.robot,
                     list(rep.cell), rep.heading, rep.tick)
            self.planner = Planner(self.robot, rep.rows, rep.cols, start=tuple(rep.cell), policy=self.policy)
            self.body = (tuple(rep.cell), rep.heading)
        self.rejoined_tick = rep.tick
        return None

    def rejoin(self, tick: Tick) -> int | None:
        """The world failed this robot (we were out of reach): re-sync the map both ways, ask for the
        body again; None when the world let us back in (planning goes on from the planner's state)."""
        # said once the world answers (one line: a robot the operator killed is refused, and the refusal
        # says so), or when it has not answered for SPAWN_SILENCE_S
        failed = f"robot {self.robot}: the world failed this robot at tick {tick.tick}; re-syncing and asking to rejoin"
        said = []

        def waiting() -> None:
            log.warning("%s", failed)
            said.append(True)

        if self.client is not None:
            try:
                self.client.sync()
            except Exception as e:  # noqa: BLE001
                waiting()
                log.warning("robot %s: re-sync failed: %s", self.robot, e)
        rep = self.spawn(timeout=REJOIN_TIMEOUT_S, rejoin=True, waiting=None if said else waiting)
        if rep is None:
            if self.stop_event.is_set():
                return EXIT_OK
            log.error("robot %s: the world did not answer the rejoin request", self.robot)
            return EXIT_NO_WORLD
        if not rep.ok:
            if rep.reason.startswith(KILLED_BY_OPERATOR):
                log.warning("robot %s: %s; ending", self.robot, rep.reason)
            else:
                log.warning("robot %s: the world failed this robot at tick %d and refused it a body: %s",
                            self.robot, tick.tick, rep.reason)
            return EXIT_FAILED
        if not said:
            log.warning("%s", failed)
        self.rejoined_tick = rep.tick
        self.rejoins += 1
        self.body = (tuple(rep.cell), rep.heading)
        self.obs_by_tick = {t: o for t, o in self.obs_by_tick.items() if t >= rep.tick}
        self.ticks = {t: x for t, x in self.ticks.items() if t >= rep.tick}
        log.info("robot %s rejoined at %s heading %d (tick %d); planning goes on", self.robot, list(rep.cell),
                 rep.heading, rep.tick)
        return None

    def _tick_for(self, t: int) -> Tick | None:
        tick = self.ticks.get(t)
        if tick is not None:
            return tick
        later = [x for x in self.ticks if x >= t]
        return self.ticks[max(later)] if later else None

    def maybe_act(self) -> int | None:
        """Act on the newest observation whose Tick has arrived (lockstep: the Tick of the same number;
        realtime: the newest one at or after it)."""
        if self.ended_status is not None:
            return None
        ready = [t for t in self.obs_by_tick if self.last_acted < t <= self.latest_tick]
        if not ready:
            return None
        obs = self.obs_by_tick[max(ready)]
        tick = self._tick_for(obs.tick)
        if tick is None:
            return None
        robots = tick.robots
        required = {r: tr.delta_seq for r, tr in robots.items() if r != self.robot}
        if not self._apply(required):
            return None if not self.stop_event.is_set() else EXIT_OK
        order, failed = self._roster(tick)
        others = {r: a for r in order if (a := robots[r].announce) is not None}
        p = self.planner
        for r in self._failed_before - failed:  # it came back: where its body was is no longer known
            p.bodies.pop(r, None)
        self._failed_before = failed
        if self.last_acted < 0:
            log.info("robot %s: first plan at tick %d, known cells %d", self.robot, obs.tick,
                     int((self.client.grid.array > 0).sum()))
        self.body = (obs.cell, obs.heading)
        dec = p.step(obs, self.client.grid, others, failed)
        seq = self.client.seq
        if dec.writes:  # numbered and kept, not put: the action carries the cells to the store and the world
            seq = self.client.publish(dec.writes, put=False).seq
        cells = tuple(dec.writes) if dec.writes else ()  # relayed by the world in the next Tick
        msg = ActionMsg(self.robot, obs.tick, dec.action.value, seq, p.announce(dec), dec.fallback, dec.events,
                        cells)
        self.last_action = wire.encode(msg)
        self.last_acted = obs.tick
        for t in [t for t in self.obs_by_tick if t <= obs.tick]:
            del self.obs_by_tick[t]
        self._put(self.keys.action(self.robot), self.last_action)
        gates = tuple(p.gates)
        if gates != self.last_gates:
            self.last_gates = gates
            self._put(self.keys.gates(self.robot), wire.encode(Gates(self.robot, gates)), block=False)
        if self.view is not None:  # compares and buffers; a throttled frame sends the changes
            st = tick.sim_time * obs.tick / tick.tick if tick.tick else 0.0
            self.view.step(obs.tick, st, dec.phase, gates, p.route_goal if p.route else None, dec.events)
            if dec.action == Action.STOP:
                self.view.note(obs.tick, f"end: {dec.phase} at {list(p.cell)}", sim_time=st)
        if dec.action == Action.STOP:
            self.ended_status = dec.phase
            log.info("robot %s ends (%s) at tick %d", self.robot, dec.phase, obs.tick)
            self._linger_after_stop()
            return EXIT_OK
        return None

    def _roster(self, tick: Tick) -> tuple[tuple[str, ...], frozenset[str]]:
        """The other robots of a Tick in robot order, and the failed ones among them: the same from one
        tick to the next unless a robot joins, fails or comes back, so kept for the Tick's ids and live
        list (sorting K ids by ``robot_order`` every tick was a K log K part of every agent's tick)."""
        key = (tuple(tick.robots), tick.live)
        if key != self._roster_key:
            me = self.robot
            order = tuple(r for r in sorted(tick.robots, key=robot_order) if r != me)
            self._roster_key = key
            self._roster_val = (order, frozenset(set(tick.robots) - set(tick.live) - {me}))
        return self._roster_val

    def _apply(self, required: dict[str, int]) -> bool:
        """Bring the replica to hold every delta the Tick names, and nothing newer (bounded: the
        client fetches gaps from the store; after APPLY_GIVE_UP_S it plans anyway, logged)."""
        t0 = time.monotonic()
        while not self.stop_event.is_set():
            if self.client.apply_up_to(required, 0.5):
                return True
            waited = time.monotonic() - t0
            if waited > APPLY_GIVE_UP_S:
                log.warning("robot %s: planning without deltas %s (have %s)", self.robot, required,
                            self.client.versions)
                return True
            log.info("robot %s: waiting %.1fs for deltas %s", self.robot, waited, required)
        return False

    def _linger_after_stop(self) -> None:
        """After STOP, stay (token up) until the world applied it, so it is not taken for a crash."""
        end = time.monotonic() + 3.0
        self._obs_wake = True  # each observation wakes us: the world may ask for our STOP again
        held = self._obs_held
        while time.monotonic() < end and not self.stop_event.is_set():
            try:
                kind, data = self.inbox.get(timeout=0.1)
            except queue.Empty:
                kind = None
            while held:
                try:
                    obs = wire.decode(held.popleft(), Observation, rows=self.rows, cols=self.cols)
                except wire.WireError:
                    continue
                if obs.tick == self.last_acted and self.last_action is not None:
                    self._put(self.keys.action(self.robot), self.last_action)
            if kind == "tick" and self.receive(kind, data) is not None:
                return

    # -- the end: the replica against the store ----------------------------------------------------

    def wait_run_end(self, timeout: float) -> None:
        """After our STOP, stay (the replica keeps taking deltas in) until the world says the run is
        over, the world's token goes, or ``timeout`` s."""
        end = time.monotonic() + timeout
        self._obs_wake = True
        while not self.run_over and not self.stop_event.is_set() and time.monotonic() < end:
            self._obs_held.clear()  # no more actions: observations are of no use
            try:
                kind, data = self.inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            if kind == "world" and not data:
                return
            if kind == "tick":
                try:
                    tick = wire.decode(data, Tick, rows=self.rows, cols=self.cols)
                except wire.WireError:
                    continue
                if tick.done:
                    self.run_over = True

    def _store_versions(self, timeout: float) -> dict[str, int] | None:
        """The store's version vector (``map/sync`` with what we hold: no snapshot)."""
        req = wire.encode(SyncRequest(versions=self.client.versions, want_snapshot=False))
        try:
            for reply in self.session.get(self.keys.sync, payload=req, timeout=timeout, encoding=_ENC_SYNC):
                if reply.ok is None:
                    continue
                try:
                    return wire.decode(reply.ok.payload.to_bytes(), SyncReply, rows=self.rows,
                                       cols=self.cols).versions
                except wire.WireError:
                    self.rejected += 1
        except Exception as e:  # noqa: BLE001
            log.debug("store query failed: %s", e)
        return None

    def converge(self, timeout: float = 10.0) -> bool:
        """Make the replica hold every delta the store holds, and the store every delta we wrote (a
        last two-way sync): True once the store's version vector is the same twice in a row and held."""
        end = time.monotonic() + timeout
        last = None
        while time.monotonic() < end:
            self.client.sync(timeout=min(2.0, max(0.1, end - time.monotonic())))
            store = self._store_versions(min(2.0, max(0.1, end - time.monotonic())))
            if store is None:
                time.sleep(0.2)
                continue
            mine = {w: v for w, v in store.items() if w != self.robot}
            if not self.client.apply_up_to(mine, max(0.1, min(3.0, end - time.monotonic()))):
                continue
            if store == last and store.get(self.robot, 0) >= self.client.seq:
                return True
            last = store
            time.sleep(0.3)
        return False

    def dump_map(self, path: str) -> None:
        """Write the replica (grid and version vector) as a ``misc-snapshot`` message to ``path``."""
        snap = Snapshot(self.rows, self.cols, bytes(self.client.grid.data), self.client.versions)
        tmp = f"{path}.tmp"
        with open(tmp, "wb") as f:
            f.write(wire.encode(snap))
        os.replace(tmp, path)

    def _check_link(self) -> None:
        """Notice our router link coming back (re-sync, action again); asked of Zenoh at most every
        ``LINK_CHECK_S`` (the loop runs at least twice a tick, and each ask costs tens of microseconds)."""
        now = time.monotonic()
        if now < self._link_checked_at + LINK_CHECK_S:
            return
        self._link_checked_at = now
        try:
            routers = bool(self.session.info.routers_zid())
            # a peer linked to the world directly and to the store's router (misc-sim) is linked while
            # the router is: the world's link alone reaches no store
            linked = routers or (not self._saw_router and bool(self.session.info.peers_zid()))
        except Exception:  # noqa: BLE001
            return
        self._saw_router = self._saw_router or routers
        if not linked and self._linked:
            self._unlinked_at = now
            log.warning("robot %s: router link down; waiting for it to come back (at most %.0f s with nothing "
                        "from the world, --idle-timeout)", self.robot, self.idle_timeout)
        if linked and not self._linked:
            self._unlinked_at = None
            log.info("robot %s: link back, re-syncing the map both ways", self.robot)
            # the world's token and its messages come back over the new link: the time the link was down
            # does not count against the world (a router restart longer than WORLD_GONE_S is no reason to
            # give up; found by tests/test_fault_injection.py)
            now = time.monotonic()
            if self._world_gone_at is not None:
                self._world_gone_at = now
            self._heard = max(self._heard, now)
            try:
                self.client.sync()
            except Exception as e:  # noqa: BLE001
                log.warning("robot %s: re-sync failed: %s", self.robot, e)
            if self.last_action is not None:
                self._put(self.keys.action(self.robot), self.last_action)
        self._linked = linked

    def _put(self, key: str, payload: bytes, block: bool = True) -> None:
        """Put on our action or gates key, through a publisher declared once per key."""
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        try:
            put_declared(self.session, self._pubs, key, payload, congestion_control=cc,
                         encoding=_ENCODINGS.get(key.rsplit("/", 1)[-1]))
        except Exception as e:  # noqa: BLE001
            log.warning("put %s failed: %s", key, e)


_ENCODINGS = {leaf: zenoh.Encoding(f"application/msgpack;{wire.schema_of(typ)}/{wire.VERSION}")
              for leaf, typ in (("action", ActionMsg), ("gates", Gates))}  # by the key's last chunk
_ENC_SPAWN = zenoh.Encoding(f"application/msgpack;{wire.schema_of(SpawnRequest)}/{wire.VERSION}")
_ENC_SYNC = zenoh.Encoding(f"application/msgpack;{wire.schema_of(SyncRequest)}/{wire.VERSION}")


def finish_dump(agent: Agent, path: str, wait: float) -> None:
    """``--dump-map``: wait for the run's end if we stopped early, converge with the store, write."""
    if agent.ended_status is not None and not agent.run_over:
        agent.wait_run_end(wait)
    ok = agent.converge(3.0 if agent.stop_event.is_set() else 10.0)  # told to stop: do not hold it up long
    try:
        agent.dump_map(path)
    except OSError as e:
        log.error("robot %s: cannot write the replica to %s: %s", agent.robot, path, e)
        return
    log.info("robot %s: replica written to %s (%s with the store; versions %s)", agent.robot, path,
             "converged" if ok else "NOT converged", agent.client.versions)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="misc-agent", description="One MISC robot: planner + map replica over Zenoh.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples (README \"The parts, one per machine if you like\"):\n"
               "  misc-agent --connect tcp/127.0.0.1:7447 --run demo --robot 1\n"
               "  misc-agent --connect tcp/STORE_HOST:7447 --run demo --robot 4 --start 32,1   "
               "added mid-run (misc-ctl add 4 --no-agent first)\n"
               "exit status: 0 done, stopped (SIGINT/SIGTERM) or run over; 2 bad arguments, or the robot runs "
               "already;\n"
               "  3 no world (no router, no answer to the spawn request within --spawn-timeout, the world gone, "
               "nothing\n"
               "  from it within --idle-timeout); 4 failed or refused by the world (starting again does not help)")
    p.add_argument("--robot", required=True, help="robot id (letters, digits, '_', '.', '-')")
    p.add_argument("--start", type=cell, default=None, metavar="ROW,COL",
                   help="ask for this start cell (0-based row and column)")
    p.add_argument("--run", default="misc", help="run id (default misc)")
    p.add_argument("--policy", choices=("rejoin", "paper"), default="rejoin",
                   help="rejoin (default): with no planned cell at its GATE the robot goes to the nearest remaining "
                   "work; paper: it stops there, as in the paper")
    p.add_argument("--lease-ms", type=int, default=ROBOT_LEASE_MS, help="transport lease (default %(default)s ms)")
    p.add_argument("--spawn-timeout", type=positive_float, default=30.0, metavar="S",
                   help="seconds to keep trying to reach the router and get a body (default 30)")
    p.add_argument("--idle-timeout", type=positive_float, default=120.0, metavar="S",
                   help="give up when the world is silent this many seconds (default 120); before the run starts, "
                        "a world whose token is up is waiting for the other robots and the agent waits with it")
    p.add_argument("--dump-map", default=None, metavar="FILE",
                   help="on exit, write the replica (synced with the store) here as a misc-snapshot message (a path that "
                        "cannot be written is refused at the start, status 2)")
    p.add_argument("--log-level", type=log_level, default="INFO", metavar="LEVEL",
                   help="DEBUG, INFO (default), WARNING or ERROR")
    add_zenoh_args(p, connects_by_default=True,
                   mode_default_help="client, or peer when --listen or --zenoh-config comes without --connect")
    # Rerun (misc_mapstore.viz.stream): agents/<id>/phase and /log, world/gates/<id>, world/robots/<id>/goal;
    # process name agent-<id>, recording id default: the run id
    add_viewer_args(p)
    return p


class AgentRerun:
    """This agent's Rerun logging (``misc_mapstore.viz.stream.AgentView``, process ``agent-<id>``, recording id
    default the run id), built in a background thread so that Rerun's import (about 0.6 s of CPU)
    overlaps opening Zenoh; :meth:`ready` waits for it before the robot joins (an import during the
    run would hold the GIL against the planner).  ``changes`` (an ``AgentChanges``, no Rerun) keeps
    every change until the view sends it."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.changes = AgentChanges(args.robot)
        self.view = None
        self._thread = threading.Thread(target=self._build, args=(args,), name="rerun-setup", daemon=True)
        self._thread.start()

    def _build(self, args: argparse.Namespace) -> None:
        try:
            from misc_mapstore.viz.stream import AgentView, Viz

            viz = Viz.from_args(args, recording_id=args.recording_id or args.run, process=f"agent-{args.robot}")
            self.view = AgentView(viz, self.changes)
        except Exception as e:  # noqa: BLE001 - no viewer, the robot goes on
            log.warning("robot %s: Rerun logging disabled: %s: %s", args.robot, type(e).__name__, e)

    def ready(self, timeout: float = 30.0) -> None:
        self._thread.join(timeout)

    def close(self, timeout: float = 10.0) -> None:
        """Send what is left and close the recording (waits for the setup, bounded)."""
        self._thread.join(timeout)
        if self.view is not None:
            self.view.close()


def no_world_hint(session, keys: Keys, timeout: float = 1.0) -> str:
    """Why no world answered: none holds the run's world token (a --run typo: the runs whose world is on
    this router are named), or one does (the run may be over); '' when the router cannot be asked."""
    try:
        if not linked(session):  # a get would find no world either
            return "; no link to the router (is misc-mapstore, or the router of --connect, still running?)"
        up, runs = token_runs(session, keys.world_token, keys.run, timeout)
    except Exception:  # noqa: BLE001 - the router is gone: nothing more to say
        return ""
    if up:
        return f"; the world of run {keys.run} is up (its run may be over)"
    if runs:
        return f"; no world on run {keys.run}, but this router has the world of run {', '.join(runs)}: check --run"
    return f"; no world on run {keys.run} (start misc-world run --run {keys.run})"


def main(argv: list[str] | None = None) -> int:
    follow_parent()  # started by misc-sim: end with it
    p = build_parser()
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format=f"%(asctime)s agent {args.robot} %(levelname)s %(message)s")
    if not valid_writer_id(args.robot):
        print(f"misc-agent: bad robot id {args.robot!r}: {WRITER_ID_RULE}", file=sys.stderr)
        return EXIT_BAD_ARGS
    if not valid_run_id(args.run):
        print(f"misc-agent: bad run id {args.run!r}: {RUN_ID_RULE}", file=sys.stderr)
        return EXIT_BAD_ARGS
    if (err := outputs_error([("--dump-map", args.dump_map)])) is not None:  # said now, not at the run's end
        print(f"misc-agent: {err}", file=sys.stderr)
        return EXIT_BAD_ARGS
    default_connect(args)  # none given: the store's router on this machine, tcp/127.0.0.1:7447
    mode = args.mode or ("client" if args.connect else "peer")
    try:
        conf = config_from_args(args, mode, lease_ms=args.lease_ms)
    except ValueError as e:
        print(f"misc-agent: {e}", file=sys.stderr)
        return EXIT_BAD_ARGS
    viewer = AgentRerun(args) if has_viewer_options(args) else None
    stop = threading.Event()
    old = stop_on_signals(stop)
    try:  # the router may not be up yet
        session = open_retry(conf, args.spawn_timeout, stop=stop.is_set, waiting=waiting_for_router(
            "misc-agent", args.connect, args.spawn_timeout, "--spawn-timeout"))
    except ListenError as e:  # its --listen port is taken: no use waiting
        print(f"misc-agent: {e}", file=sys.stderr)
        return EXIT_BAD_ARGS
    except RuntimeError as e:
        print(f"misc-agent: {e}", file=sys.stderr)
        return EXIT_NO_WORLD
    agent = Agent(session, Keys(args.run), args.robot, start=args.start, policy=args.policy,
                  spawn_timeout=args.spawn_timeout, idle_timeout=args.idle_timeout)
    agent.stop_event = stop
    try:
        if viewer is not None:
            viewer.ready()  # Rerun set up before the robot joins: none of it during the run
        if agent.token_held(DUPLICATE_WAIT_S, stop):
            print(f"misc-agent {args.robot}: robot {args.robot} is already running in run {args.run} (another "
                  f"process holds its liveliness token {Keys(args.run).robot_token(args.robot)}); "
                  "not starting a second one", file=sys.stderr)
            return EXIT_BAD_ARGS
        agent.declare()

        def waiting() -> None:  # before, nothing was said until --spawn-timeout (30 s: a run over, a --run typo)
            print(f"misc-agent {args.robot}: no world has answered the spawn request yet; asking for up to "
                  f"{args.spawn_timeout:g} s (--spawn-timeout){no_world_hint(session, Keys(args.run))}",
                  file=sys.stderr, flush=True)

        rep = agent.spawn(waiting=waiting)
        if rep is None:
            if stop.is_set():
                log.info("%s", agent.stopped_line())
                return EXIT_OK
            print(f"misc-agent {args.robot}: the world did not answer the spawn request within {args.spawn_timeout:g} s "
                  f"(--spawn-timeout){no_world_hint(session, Keys(args.run))}", file=sys.stderr)
            return EXIT_NO_WORLD
        if not rep.ok:
            print(f"misc-agent {args.robot}: spawn refused: {rep.reason}", file=sys.stderr)
            # the world answered no (the run is over, the id is taken, the cell is blocked or reserved):
            # starting again does not help (systemd's RestartPreventExitStatus), unless our token had only
            # not reached the world within --spawn-timeout
            return EXIT_NO_WORLD if _TOKEN_NOT_SEEN in rep.reason else EXIT_FAILED
        log.info("robot %s has a body at %s heading %d (tick %d)", args.robot, list(rep.cell), rep.heading, rep.tick)
        agent.start(rep)
        if viewer is not None:
            viewer.changes.cell_size = float(rep.cell_size or 1.0)
            agent.view = viewer.changes
        rc = agent.run()
        if stop.is_set() and not agent.run_over:  # Ctrl-C, SIGTERM: said, with where the robot was
            log.info("%s", agent.stopped_line())
        if args.dump_map:
            finish_dump(agent, args.dump_map, args.idle_timeout)
        return rc
    finally:
        if viewer is not None:
            viewer.close()
        agent.close()
        session.close()
        for s, h in old.items():
            signal.signal(s, h)


if __name__ == "__main__":
    sys.exit(main())
