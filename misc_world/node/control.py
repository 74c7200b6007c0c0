"""Control of a running world: ``misc/R/ctl`` (queryable, ``Control``), answered with JSON
``{"ok": bool, ...}``.

- ``status``: the run's state (tick, live / failed / lost robots, coverage, rejected messages);
- ``kill ID``: the robot fails at once (a lost robot waiting to rejoin: for good);
- ``add ID [cell]``: checks the id and the cell and reserves it; the robot itself joins when its
  agent asks to spawn (:mod:`misc_world.node.membership`).

The request may be msgpack or JSON (``{"command": "status"}``: ``robot`` and ``cell`` may be left out);
the answer is always JSON (``application/json``) from ``misc/R/ctl``.  A get with no payload, or a
wildcard query (``misc/R/**``), is answered with the status and not counted as rejected.

Selector parameters: ``?at=T`` schedules the kill/add for tick T (the kill happens before tick T is
planned, as in the in-process engine; :meth:`Control.run_schedule` at each tick); ``?hold=S`` on an
add makes a lockstep clock wait (at most S s) for that robot to join, at T or now.  ``misc-sim``
schedules its ``--kill``/``--add`` this way, so its runs equal the in-process engine's.

State (set up by :meth:`Control.init_control`): ``reserved`` cells, ``holds`` of the lockstep clock,
``kill_at`` and ``add_at``.
"""

from __future__ import annotations

import json
import logging
import time

import zenoh

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol import jsonview
from misc_mapstore.protocol.cells import Cell
from misc_mapstore.protocol.lattice import valid_writer_id
from misc_mapstore.protocol.messages import Control as ControlMsg
from misc_mapstore.protocol.messages import Status
from misc_mapstore.zenoh_cfg import drop_query

log = logging.getLogger("misc.world")
ENC_JSON = zenoh.Encoding(jsonview.JSON)
CONTROL_DEFAULTS = {"robot": "", "cell": None}  # fields a JSON control request may leave out


class Control:
    """The world node's control part (a mixin of :class:`misc_world.node.node.WorldNode`)."""

    def init_control(self) -> None:
        self.reserved: dict[str, Cell | None] = {}  # ctl add: id -> cell
        self.holds: dict[str, float] = {}  # ctl add with ?hold=S: the clock waits for that robot until then
        self.kill_at: dict[int, list[str]] = {}  # ctl kill with ?at=T
        self.killed: dict[str, int] = {}  # robots the operator killed -> the tick (a rejoin's refusal says so)
        # ctl add with ?at=T: robot -> (T, hold seconds, cell or None), in the order they were scheduled
        self.add_at: dict[str, tuple[int, float, Cell | None]] = {}
        self.scheduled_adds: set[str] = set()  # every robot scheduled with ?at=T that has not joined
        self.refused_adds: dict[str, str] = {}  # scheduled adds refused at their tick: robot -> why
        # scheduled adds due, with a cell, whose agent has not asked yet: robot -> until when (its hold) such
        # an add into a room nobody else reaches keeps the run going, under either clock (``core.add_cells``)
        self.add_until: dict[str, float] = {}

    def on_ctl(self, query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if not payload or str(query.key_expr) != self.keys.ctl:
                query.reply(self.keys.ctl, json.dumps(self.status()).encode(), encoding=ENC_JSON)
                return
            try:
                # no grid bounds here: a well-formed add of a cell off the map is refused by control() with
                # its reason, not counted as a rejected (malformed) message
                ctl = jsonview.decode_payload(payload, ControlMsg, str(query.encoding), defaults=CONTROL_DEFAULTS)
            except wire.WireError as e:
                self.reject("ctl: malformed")
                answer = {"ok": False, "reason": f"malformed control message: {e}"}
            else:
                hold, at = ctl_params(query)
                if at is not None and ctl.command in ("kill", "add"):
                    answer = self.schedule(ctl, at, hold)
                else:
                    answer = self.control(ctl)
                    if ctl.command == "add" and answer.get("ok") and hold > 0 and self.opts.clock == "lockstep":
                        self.holds[ctl.robot] = time.monotonic() + hold
                        answer["hold_s"] = hold
            query.reply(self.keys.ctl, json.dumps(answer).encode(), encoding=ENC_JSON)
        finally:
            drop_query(query)

    def control(self, ctl: ControlMsg) -> dict:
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
                self.killed[rid] = core.tick
                log.info("robot %s (lost) killed by control at tick %d", rid, core.tick)
                return {"ok": True, "robot": rid, "tick": core.tick, "cell": list(core.engine.state(rid).cell)}
            if slot.status != Status.RUNNING.value:
                return {"ok": False, "reason": f"robot {rid} is not running (status {slot.status})"}
            self.pending.pop(rid, None)
            core.fail(rid, "kill")
            self.killed[rid] = core.tick
            log.info("robot %s killed by control at tick %d", rid, core.tick)
            return {"ok": True, "robot": rid, "tick": core.tick, "cell": list(core.engine.state(rid).cell)}
        if ctl.command == "add":
            if self.finished:
                return {"ok": False, "reason": "the run is over"}
            if rid in core.slots:
                return {"ok": False, "reason": self._joined_already(rid)}
            if rid in self.add_at:
                return {"ok": False, "reason": f"robot {rid} is already scheduled to be added at tick {self.add_at[rid][0]}"}
            if rid in self.reserved:  # a second misc-ctl add started a second agent, which exited 2
                held = self.reserved[rid]
                start = f" --start {held[0]},{held[1]}" if held is not None else ""
                return {"ok": False, "reason": f"robot {rid} is already added (cell {list(held) if held else None}) "
                        f"and its agent has not asked for its body yet: the agent the first misc-ctl add started "
                        f"may still be starting (its --agent-log says); after add --no-agent, start it with "
                        f"misc-agent --robot {rid}{start}; or add another id"}
            if ctl.cell is not None:
                cell = tuple(ctl.cell)
                why = self.cell_refusal(cell)
                if why is not None:
                    return {"ok": False, "reason": why}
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

    def _joined_already(self, rid: str) -> str:
        """Why ``add`` of a robot that had a body in this run is refused: an id is used once (before, 'robot 1
        already joined this run' alone, for a robot killed a moment ago too)."""
        status = self.core.slots[rid].status
        return (f"robot {rid} already joined this run (status {status}): an id is used once, a failed robot's "
                "too; add another id")

    def cell_refusal(self, cell: Cell) -> str | None:
        """Why an added robot cannot start at ``cell`` (off the map, or blocked), or None."""
        if not self.plan.in_bounds(cell):
            return (f"cell {list(cell)} is outside the map ({self.plan.rows} rows x {self.plan.cols} cols: "
                    f"ROW 0-{self.plan.rows - 1}, COL 0-{self.plan.cols - 1})")
        if not self.plan.is_free(cell):
            return f"cell {list(cell)} is blocked (a wall or an obstacle)"
        return None

    def schedule(self, ctl: ControlMsg, at: int, hold: float) -> dict:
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
            return {"ok": False, "reason": self._joined_already(rid)}
        cell = None
        if ctl.cell is not None:
            cell = tuple(ctl.cell)
            why = self.cell_refusal(cell)
            if why is not None:
                return {"ok": False, "reason": why}
        # the cell is reserved (or picked) when tick T comes, as the in-process engine does it then
        self.add_at[rid] = (at, hold if hold > 0 else 30.0, cell)
        self.scheduled_adds.add(rid)
        return {"ok": True, "robot": rid, "scheduled": at, "cell": list(ctl.cell) if ctl.cell else None}

    def run_schedule(self) -> None:
        """Scheduled kills and adds due at the current tick."""
        t = self.core.tick
        for at in sorted(a for a in self.kill_at if a <= t):
            for rid in self.kill_at.pop(at):
                self.pending.pop(rid, None)
                self.lost_at.pop(rid, None)
                if self.core.fail(rid, "kill") or self.core.expire(rid):
                    self.killed[rid] = t
                    log.info("robot %s killed at tick %d (scheduled for %d)", rid, t, at)
        for rid, (at, hold, cell) in list(self.add_at.items()):
            if at <= t:
                del self.add_at[rid]
                if rid in self.core.slots:
                    continue
                # in the order they were scheduled (misc-sim: the --add order, the in-process engine's):
                # each add due now gets its cell before its agent asks, whatever order the agents ask in
                if cell is None:
                    cell = self._pick_add_cell(rid)
                elif cell in self.occupied_cells(rid):
                    # a body there, or an add due before it took the cell: refused now, as in-process.
                    # Before: both adds reserved it, each agent was refused for the other's reservation
                    # and neither robot joined (add-never-joined twice)
                    why = f"cell {list(cell)} blocked or occupied"
                    self.scheduled_adds.discard(rid)
                    self.refused_adds[rid] = why
                    self.core.recorder.event(t, "add-refused", rid, reason=why)
                    log.info("robot %s not added at tick %d: %s", rid, t, why)
                    continue
                if cell is not None:
                    self.reserved[rid] = cell
                self.add_until[rid] = time.monotonic() + hold
                if self.opts.clock == "lockstep":
                    self.holds[rid] = time.monotonic() + hold
        self.core.next_add = min((a[0] for a in self.add_at.values()), default=None)
        slots, now = self.core.slots, time.monotonic()
        awaited = [rid for rid, until in self.add_until.items() if until > now and rid in self.scheduled_adds
                   and rid not in slots and rid not in self.add_at]
        # an add due whose agent has not asked for its body yet (it starts when misc-sim sees the tick):
        # while within its hold, a run whose robots all failed waits for it under the realtime clock too
        # (the lockstep clock holds for it; before, a realtime run ended at that tick, the add never joined)
        self.core.adds_awaited = bool(awaited)
        self.core.add_cells = tuple(a[2] for rid, a in self.add_at.items() if a[2] is not None and rid not in slots) + \
            tuple(c for rid in awaited if (c := self.reserved.get(rid)) is not None)

    def _pick_add_cell(self, rid: str) -> Cell | None:
        from misc_world.floorplan import MapError
        from misc_world.floorplan.starts import pick_add_cell

        try:
            return tuple(pick_add_cell(self.plan, self.occupied_cells(rid), self.core.recorder.covered,
                                       self.core.live_cells()))
        except MapError:
            return None


def ctl_params(query) -> tuple[float, int | None]:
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
