"""Who is in the run: spawn requests, liveliness tokens, lost robots and their comeback.

- ``misc/R/robot/*/spawn`` (queryable): ``SpawnRequest`` -> ``SpawnReply``.  A request without a cell
  gets the map's (or ``--start``) cell for that id before the run starts, a free cell for a robot added
  mid-run, or the cell reserved for it by ``ctl add``; a blocked, occupied or reserved cell is refused
  with the reason; a retry of a granted spawn gets the same answer.
- ``misc/R/robot/*`` (liveliness): a token that goes away fails its robot (its body stays), judged
  ``LOST_GRACE_S`` after the delete: a token lost together with the world's own router link is not a
  failure; such a robot is failed only if its token has not come back ``LINK_BACK_GRACE_S`` after the
  link is up again.
- rejoin (``--rejoin-grace S`` > 0): a lost robot is failed to the others and to the metrics at once,
  but its slot and body wait S seconds: a spawn request of that id within them revives it at its
  body's cell; after S seconds the body turns static for good.
- a robot lost before the run starts (its agent crashed or was stopped while the world waited for the
  others) is held so, whatever S, until the run starts: it is not one of ``--robots K``, and its token
  back (its agent thawed, or started again) revives it at its start cell; from the start on it has
  the S seconds of any lost robot.  Before, it was failed for good at tick 0, counted as joined, and its
  agent started again was refused (exit 4: systemd does not start it again).

State (set up by :meth:`Membership.init_membership`): ``tokens``, the lost robots waiting to be judged,
the suspects lost with our own link, ``lost_at`` (robots that may still rejoin) and ``rejoined``.
"""

from __future__ import annotations

import json
import logging
import time

import zenoh

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.cells import Cell
from misc_mapstore.protocol.lattice import valid_writer_id
from misc_mapstore.protocol.messages import KILLED_BY_OPERATOR, Action, SpawnReply, SpawnRequest, Status
from misc_mapstore.zenoh_cfg import drop_query

ENC_SPAWN_REPLY = zenoh.Encoding(f"application/msgpack;{wire.schema_of(SpawnReply)}/{wire.VERSION}")
ENC_JSON = zenoh.Encoding("application/json")

log = logging.getLogger("misc.world")

LOST_GRACE_S = 0.3  # a token delete is judged this long after it arrived (is our own link down?)
LINK_BACK_GRACE_S = 3.0  # after our link came back, a robot whose token did not come back is lost


class Membership:
    """The world node's membership part (a mixin of :class:`misc_world.node.node.WorldNode`)."""

    def init_membership(self) -> None:
        self.tokens: set[str] = set()  # robot ids whose liveliness token is up
        self._lost: list[tuple[float, str, tuple]] = []  # (time, robot, routers at delete time)
        self._suspect: set[str] = set()  # lost while our own link was down
        self._connected_since: float | None = time.monotonic()
        self._down_since: float | None = None  # our router link went down then (None: it is up)
        self.link_gave_up = False  # the link stayed down past --link-timeout: the run was ended
        self.lost_at: dict[str, float] = {}  # suspended robot -> when (it may rejoin until + rejoin_grace)
        self.rejoined: dict[str, int] = {}  # robot -> tick it last rejoined (older actions are stale)
        self.left_before_start: set[str] = set()  # held robots lost before the run started

    # -- tokens ----------------------------------------------------------------------------------

    def on_live(self, sample) -> None:
        rid = self.keys.robot_of(str(sample.key_expr))
        key = str(sample.key_expr)
        if rid is None or key != self.keys.robot_token(rid) or not valid_writer_id(rid):
            return  # a token deeper in the tree: not a robot
        if sample.kind == zenoh.SampleKind.PUT:
            self.tokens.add(rid)
            self._suspect.discard(rid)
            if rid in self.left_before_start and not self.started:
                # its agent is back before the start (thawed, its link back, or started again): in the run
                # again; a frozen agent asks for nothing until a tick says it failed, and no tick would come
                self.rejoin(rid)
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
                if self.watches_router() and (not self.connected() or self._routers() != routers):
                    self._suspect.add(rid)  # our own link went down with it
                    continue
                self.fail_lost(rid, "lost")
            self._lost = keep
        conn = self.connected()
        if not conn:
            if self._connected_since is not None:
                # one line for either clock (the realtime clock said it again in its own words: two lines for
                # the one event, and two more at link back)
                log.warning("router link down at tick %d: the clock stops until it is back (robots whose token "
                            "went with it are judged then)", self.core.tick)
                self._down_since = now
            self._connected_since = None
            # a router gone for good (its process killed, never started again): the clock has stopped and
            # every agent gives up after its --idle-timeout; before, the world waited for ever
            limit = self.opts.link_timeout
            if self._down_since is not None and limit > 0 and now - self._down_since > limit \
                    and not self.link_gave_up:
                self.link_gave_up = True
                log.error("no router link for %.0f s (--link-timeout) at tick %d: the run ends here, incomplete",
                          limit, self.core.tick)
                self.stop_event.set()
        elif self._connected_since is None:
            self._connected_since = now
            self._down_since = None
            log.info("router link back: the clock goes on at tick %d; re-sending observations", self.core.tick)
            self.obs_sent_at = {r: 0.0 for r in self.obs_sent_at}
        if self._suspect and conn and self._connected_since is not None and \
                now - self._connected_since > LINK_BACK_GRACE_S:
            for rid in sorted(self._suspect):
                if rid not in self.tokens:
                    self.fail_lost(rid, "lost")
            self._suspect.clear()
        if self.started and self.left_before_start:  # their --rejoin-grace counts from the start
            for rid in sorted(self.left_before_start):
                self.lost_at[rid] = now
            self.left_before_start.clear()
        for rid, t in list(self.lost_at.items()):
            if now - t > self.opts.rejoin_grace:
                del self.lost_at[rid]
                if self.core.expire(rid):
                    log.info("robot %s did not come back within %.0f s: failed for good", rid,
                             self.opts.rejoin_grace)

    def fail_lost(self, rid: str, why: str) -> None:
        slot = self.core.slots.get(rid)
        if slot is None or self.finished:
            # the run is over (its last Tick said so): an agent that leaves then is no failure; before, a run
            # stopped at --max-ticks logged "robot 1 failed (its liveliness token went away)" for each robot
            # as its agent left, while the report said it was running
            return
        msg = self.pending.get(rid)
        if msg is not None and msg.action == Action.STOP.value:
            return  # it said goodbye and left: the STOP is applied with the tick
        if not self.started and not self.finished:
            if self.core.suspend(rid, why):
                self.left_before_start.add(rid)
                self.pending.pop(rid, None)
                log.info("robot %s lost (%s) before the run started: not one of the %d robots the run waits "
                         "for until its agent asks for its body again", rid, _why(why), self.opts.robots)
            return
        if self.opts.rejoin_grace > 0:
            if self.core.suspend(rid, why):
                self.lost_at[rid] = time.monotonic()
                self.pending.pop(rid, None)
                log.info("robot %s lost (%s) at tick %d; its body and slot wait %.0f s for it to rejoin", rid,
                         _why(why), self.core.tick, self.opts.rejoin_grace)
            return
        if self.core.fail(rid, why):
            log.info("robot %s failed (%s) at tick %d", rid, _why(why), self.core.tick)
            self.pending.pop(rid, None)

    def rejoin(self, rid: str) -> bool:
        """A suspended robot asked for its body again (a spawn request within the grace): it runs
        again from its body's cell; in lockstep it is in the barrier from the next tick on."""
        if self.finished or not self.core.revive(rid):
            return False
        self.lost_at.pop(rid, None)
        self.left_before_start.discard(rid)
        self._suspect.discard(rid)
        self._lost = [x for x in self._lost if x[1] != rid]
        self.pending.pop(rid, None)
        self.expect.pop(rid, None)
        self.acted.discard(rid)  # its first action again gets the extra time (its replica re-syncs)
        self.rejoined[rid] = self.core.tick
        self.joined_at[rid] = time.monotonic()
        st = self.core.engine.state(rid)
        log.info("robot %s rejoined at %s heading %d (tick %d)", rid, list(st.cell), st.heading, self.core.tick)
        if self.started and self.opts.clock == "realtime":
            self.publish_obs(rid)
        return True

    def link_up_for(self) -> float:
        """Seconds our router link has been up (0 while it is down)."""
        since = self._connected_since
        return 0.0 if since is None else time.monotonic() - since

    # -- spawn -----------------------------------------------------------------------------------

    def on_spawn(self, query) -> None:
        """A body for the robot of the key.  Only a ``misc-spawn/1`` payload on one robot's own key asks
        for one; a wildcard query is not answered (it is for no robot in particular) and a get with no
        payload gets a JSON line saying how to ask: neither is counted as rejected."""
        rid = self.keys.robot_of(str(query.key_expr))
        try:
            if rid is None or not valid_writer_id(rid) or str(query.key_expr) != self.keys.spawn(rid):
                return  # exploring (misc/R/**, misc/R/robot/*/spawn): ignored
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if not payload:
                query.reply(self.keys.spawn(rid), json.dumps(
                    {"ok": False, "robot": rid, "reason": "ask for a body with a misc-spawn/1 payload "
                     "(see docs/protocol.md)"}).encode(), encoding=ENC_JSON)
                return
            try:
                req = wire.decode(payload, SpawnRequest, rows=self.plan.rows, cols=self.plan.cols)
            except wire.WireError as e:
                off = self._off_grid_start(payload, rid)
                if off is not None:
                    # a well-formed request for a cell off this map (misc-agent --start 500,500): the user's
                    # cell, said as misc-ctl says it (was 'malformed spawn request: spawn start: cell (500,
                    # 500) outside the grid', as if the agent were broken); not counted as rejected
                    self._reply(rid, query, SpawnReply(rid, False, None, 0, reason=off))
                    return
                self.reject("spawn: malformed")
                self._reply(rid, query, SpawnReply(rid, False, None, 0, reason=f"malformed spawn request: {e}"))
                return
            if req.robot != rid:
                self.reject("spawn: robot id does not match key")
                self._reply(rid, query, SpawnReply(rid, False, None, 0, reason="robot id does not match the key"))
                return
            self._reply(rid, query, self.spawn(rid, req.start))
        finally:
            drop_query(query)

    def _off_grid_start(self, payload: bytes, rid: str) -> str | None:
        """Why a spawn request that decodes but for its start cell cannot start there (off the map:
        ``Control.cell_refusal``'s words), or None."""
        try:
            req = wire.decode(payload, SpawnRequest)
        except wire.WireError:
            return None
        if req.robot != rid or req.start is None or self.plan.in_bounds(tuple(req.start)):
            return None
        return self.cell_refusal(tuple(req.start))  # type: ignore[attr-defined]

    def _reply(self, rid: str, query, msg: SpawnReply) -> None:
        query.reply(self.keys.spawn(rid), wire.encode(msg), encoding=ENC_SPAWN_REPLY)

    def spawn(self, rid: str, start: Cell | None) -> SpawnReply:
        core, plan = self.core, self.plan
        base = dict(rows=plan.rows, cols=plan.cols, cell_size=float(plan.cell_size), run=self.opts.run)
        slot = core.slots.get(rid)
        if not self.token_up(rid):
            # a body only for a requester that holds the robot's token (so that it is failed when it goes)
            return SpawnReply(rid, False, None, 0, reason=f"robot {rid} holds no liveliness token "
                              f"({self.keys.robot_token(rid)}): declare it before asking for a body",
                              tick=core.tick, **base)
        if slot is not None and rid in core.held and self.rejoin(rid):
            st = core.engine.state(rid)  # the body is where it stopped, whatever cell was asked for
            return SpawnReply(rid, True, st.cell, st.heading, tick=core.tick, **base)
        if slot is not None:
            if slot.status == Status.RUNNING.value and rid in self.acted and rid not in core.held:
                # its body is being driven: a second agent with this id is refused (issue 11 item 7)
                return SpawnReply(rid, False, None, 0, reason=f"robot {rid} is live (another agent drives its "
                                  "body): refused", tick=core.tick, **base)
            if slot.status == Status.RUNNING.value:
                st = core.engine.state(rid)  # a retry of a spawn already granted
                if start is None or tuple(start) == slot.start or tuple(start) == st.cell:
                    return SpawnReply(rid, True, st.cell, st.heading, tick=core.tick, **base)
            if rid in self.killed:  # the agent says so in one line (was "already joined this run (status failed)")
                return SpawnReply(rid, False, None, 0, reason=f"{KILLED_BY_OPERATOR} at tick {self.killed[rid]} "
                                  "(misc-ctl kill): a killed robot cannot rejoin", tick=core.tick, **base)
            why = ""
            if slot.status == Status.FAILED.value:
                # how to let it come back, said (before: only 'and cannot rejoin')
                grace = self.opts.rejoin_grace
                why = (" and cannot rejoin (the world's --rejoin-grace is 0: a lost robot is failed for good; give "
                       "misc-world run / misc-sim --rejoin-grace S to let it come back within S seconds)" if grace <= 0
                       else f" and cannot rejoin (it was not back within the world's --rejoin-grace of {grace:g} s)")
            return SpawnReply(rid, False, None, 0, reason=f"robot {rid} already joined this run "
                              f"(status {slot.status}){why}", tick=core.tick, **base)
        if self.finished:
            return SpawnReply(rid, False, None, 0, reason="the run is over", tick=core.tick, **base)
        if rid in self.refused_adds:  # not later, once the cell is free: the run is the in-process one
            return SpawnReply(rid, False, None, 0, reason=self.refused_adds[rid], tick=core.tick, **base)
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
        from misc_world.floorplan.starts import start_heading

        heading = start_heading(plan, cell)
        try:
            st = core.spawn(rid, cell, heading, initial=not self.started and rid not in self.add_at)
        except ValueError as e:
            if rid in self.scheduled_adds and rid not in self.add_at:  # its tick came: refused, as in-process
                self.scheduled_adds.discard(rid)
                self.reserved.pop(rid, None)
                self.holds.pop(rid, None)
                core.recorder.event(core.tick, "add-refused", rid, reason=f"cell {list(cell)} blocked or occupied")
                log.info("robot %s not added at tick %d: %s", rid, core.tick, e)
            return SpawnReply(rid, False, None, 0, reason=str(e), tick=core.tick, **base)
        self.reserved.pop(rid, None)
        self.holds.pop(rid, None)
        log.info("robot %s joined at %s heading %d (tick %d)", rid, list(cell), heading, core.tick)
        self.joined_at[rid] = time.monotonic()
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
        from misc_world.floorplan.starts import pick_add_cell

        if rid in self.opts.starts:
            return self.opts.starts[rid]
        if not self.started and rid not in self.add_at:  # a scheduled add's cell is picked as an add's
            cell = self.initial_start(rid)
            if cell is not None:
                return cell
        from misc_world.floorplan import MapError

        try:
            cell = pick_add_cell(self.plan, self.occupied_cells(rid), self.core.recorder.covered, self.core.live_cells())
        except MapError as e:
            raise ValueError(str(e)) from None
        return tuple(cell)

    def initial_start(self, rid: str) -> Cell | None:
        from misc_world.floorplan.starts import resolve_starts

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


def _why(why: str) -> str:
    """A failure's reason as the world's log says it ("lost" read "robot 2 lost (lost)")."""
    return {"lost": "its liveliness token went away", "deadline": "it missed its deadline"}.get(why, why)
