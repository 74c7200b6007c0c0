"""The world's lockstep core: membership, the tick, observations and metrics, with no I/O.

Both the in-process runner (``misc_world.launch.inprocess``) and the Zenoh world process
(``misc_world.node``) run their ticks through :func:`run_tick`: the events due at this tick (kills,
adds), the end-of-run rule (:meth:`WorldCore.over`), one action per live robot gathered by the caller
(planners in this process, or agents over Zenoh), and :meth:`WorldCore.step`.  They hand out the
observations and the tick message the core makes.  The core never decides where a robot goes.

A run is over at ``max_ticks``, when no robot is live, or :func:`end_grace_ticks` ticks after coverage
completed (time for the robots to end on their own: ``2 * (rows + cols) + 50``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from misc_mapstore.protocol.cells import Cell, parse_cell, robot_order
from misc_mapstore.protocol.frozen import fast_init
from misc_mapstore.protocol.messages import Action, Announce, Observation, Status, Tick, TickRobot
from misc_world.core.metrics import RunRecorder
from misc_world.engines.engine import BodyState, Engine
from misc_world.floorplan.plan import FloorPlan

_STOP = Action.STOP
TICK_SECONDS = 0.5  # simulated time of one tick (one cell at 2 cells/s)


def end_grace_ticks(plan: FloorPlan) -> int:
    """Ticks the robots get after coverage completes to end on their own."""
    return 2 * (plan.rows + plan.cols) + 50


@fast_init
@dataclass(frozen=True, slots=True)
class RobotAction:
    """One robot's action for a tick, as the world receives it."""

    action: Action
    announce: Announce | None = None
    delta_seq: int = 0
    fallback: bool = False
    events: tuple[str, ...] = ()  # the planner's events ("hand-over", "gate-set R,C", ...)


@dataclass
class Slot:
    robot: str
    start: Cell
    status: str = Status.RUNNING.value
    announce: Announce | None = None
    delta_seq: int = 0


class WorldCore:
    def __init__(self, plan: FloorPlan, engine: Engine, recorder: RunRecorder) -> None:
        self.plan = plan
        self.engine = engine
        self.recorder = recorder
        self.tick = 0
        self.slots: dict[str, Slot] = {}
        self.held: set[str] = set()  # suspended robots: failed to the others, body held for a comeback
        self._live: list[str] | None = None  # live() in order, until a robot's status changes
        # the tick of the next scheduled add still to come (set by the engine's schedule): while there
        # is one, a run whose robots all failed goes on to it (the added robot may finish the work)
        self.next_add: int | None = None
        # the cells of the adds still to come that name one: an add into a room no robot of the run can
        # reach brings work, so the run waits for it (before, it ended 'complete' without that room)
        self.add_cells: tuple[Cell, ...] = ()
        # adds whose tick came and whose robot has not joined yet, waited for (the world process: an agent
        # that starts at that tick, within its hold): to a run whose robots all failed, adds still to come
        self.adds_awaited = False

    # -- membership ----------------------------------------------------------------------------

    def spawn(self, robot: str, cell: Cell, heading: int, *, initial: bool) -> BodyState:
        """Give a robot a body; ValueError with a reason if the cell is blocked or taken."""
        if robot in self.slots:
            raise ValueError(f"robot {robot} already joined this run")
        st = self.engine.add_robot(robot, cell, heading)
        self.slots[robot] = Slot(robot, cell)
        self._live = None
        self.recorder.add_robot(robot, cell, self.tick, initial=initial)
        return st

    def fail(self, robot: str, why: str = "kill") -> bool:
        """The robot failed (killed, lost, silent): its body stays, a static obstacle."""
        slot = self.slots.get(robot)
        if slot is None or slot.status == Status.FAILED.value:
            return False
        if slot.status != Status.RUNNING.value:
            # it had ended on its own already; its body is an obstacle either way
            return False
        self.engine.fail_robot(robot)
        slot.status = Status.FAILED.value
        self._live = None
        self.recorder.fail_robot(robot, self.tick, self.engine.state(robot).cell, why)
        return True

    def suspend(self, robot: str, why: str = "lost") -> bool:
        """The robot is out of reach (its link is gone, it is silent): to the others and to the metrics
        it failed (its body an obstacle where it stopped), but the engine holds its body still (it waits
        each tick) so it can come back (:meth:`revive`) or be failed for good (:meth:`expire`)."""
        slot = self.slots.get(robot)
        if slot is None or slot.status != Status.RUNNING.value:
            return False
        slot.status = Status.FAILED.value
        self._live = None
        self.held.add(robot)
        self.recorder.fail_robot(robot, self.tick, self.engine.state(robot).cell, why)
        return True

    def revive(self, robot: str) -> bool:
        """A suspended robot is back: it runs again from where its body is (a ``rejoin`` event)."""
        if robot not in self.held:
            return False
        self.held.discard(robot)
        self.slots[robot].status = Status.RUNNING.value
        self._live = None
        self.recorder.revive_robot(robot, self.tick, self.engine.state(robot).cell)
        return True

    def expire(self, robot: str) -> bool:
        """A suspended robot did not come back: its body turns static for good (it stays failed)."""
        if robot not in self.held:
            return False
        self.held.discard(robot)
        self.engine.fail_robot(robot)
        return True

    def over(self, max_ticks: int, grace_ticks: int | None = None) -> bool:
        """The run is over: ``max_ticks`` reached, no robot live (but for an add scheduled for a later
        tick while coverage is incomplete), or coverage complete for ``grace_ticks`` ticks (default :func:`end_grace_ticks`);
        never before an add to come whose cell lies where no robot of the run can drive (``add_cells``)."""
        if self.tick >= max_ticks:
            return True
        if self.add_cells and any(self.recorder.brings_work(c) for c in self.add_cells):
            return False  # an add to come brings a room nobody else can reach: it is work still to do
        if not self.live():  # unless coverage is still incomplete and an add is to come
            if self.recorder.makespan is not None:
                return True
            return not self.adds_awaited and (self.next_add is None or self.next_add <= self.tick)
        done_at = self.recorder.makespan
        grace = end_grace_ticks(self.plan) if grace_ticks is None else grace_ticks
        return done_at is not None and self.tick - done_at >= grace

    def live(self) -> list[str]:
        live = self._live
        if live is None:
            live = self._live = sorted((r for r, s in self.slots.items() if s.status == Status.RUNNING.value),
                                       key=robot_order)
        return list(live)

    def live_cells(self) -> list[Cell]:
        """Cells of the robots at work (an added robot's room is chosen by the work left per robot)."""
        at = self.engine.occupied()
        return [at[r] for r in self.live() if r in at]

    def failed(self) -> list[str]:
        return sorted((r for r, s in self.slots.items() if s.status == Status.FAILED.value), key=robot_order)

    # -- messages ------------------------------------------------------------------------------

    def observation(self, robot: str) -> Observation:
        st = self.engine.state(robot)
        return Observation(robot, self.tick, st.cell, st.heading, st.contacts, st.bumped, st.bump_proof)

    def tick_message(self, done: bool = False, relay: Mapping[str, tuple] | None = None) -> Tick:
        """The Tick of the current tick; ``relay``: per robot the ``(seq, cells)`` deltas to pass on."""
        relay = relay or {}
        robots = {r: TickRobot(s.delta_seq, s.announce, relay.get(r, ())) for r, s in self.slots.items()}
        return Tick(self.tick, self.tick * TICK_SECONDS, robots, tuple(self.live()), tuple(self.failed()), done)

    def _planner_event(self, robot: str, ev: str, tick: int | None = None) -> None:
        """Record a planner event ("hand-over", "gate-set R,C", ...) in the report (at ``tick``, by
        default the current one)."""
        name, _, arg = ev.partition(" ")
        t = self.tick if tick is None else tick
        try:
            self.recorder.event(t, name, robot, cell=list(parse_cell(arg)))
        except ValueError:  # no cell, or not one
            self.recorder.event(t, name, robot)

    # -- one tick ------------------------------------------------------------------------------

    def step(self, actions: Mapping[str, RobotAction]) -> dict[str, BodyState]:
        """Apply one action per live robot (a robot missing from ``actions`` waits)."""
        moves: dict[str, Action] = {}
        slots = self.slots
        for robot in self.live():
            ra = actions.get(robot)
            slot = slots[robot]
            if ra is None:
                moves[robot] = Action.WAIT
                continue
            if ra.events:
                for ev in ra.events:
                    self._planner_event(robot, ev)
            if ra.announce is not None:
                slot.announce = ra.announce
            if ra.delta_seq > slot.delta_seq:
                slot.delta_seq = ra.delta_seq
            if ra.action == _STOP:
                status = Status.STOPPED.value
                if ra.announce is not None and ra.announce.phase == "done":
                    status = Status.DONE.value
                slot.status = status
                self._live = None
                self.engine.fail_robot(robot)  # its body stays where it ended
                self.recorder.end_robot(robot, self.tick, status)
                continue
            moves[robot] = ra.action
        recorded = list(moves)
        if self.held:
            for robot in sorted(self.held, key=robot_order):
                moves[robot] = Action.WAIT  # a suspended robot's body stands still (not in the metrics)
        states = self.engine.step(moves)
        record = self.recorder.record
        get = actions.get
        for robot in recorded:
            st = states[robot]
            ra = get(robot)
            record(robot, moves[robot], st.cell, moved=st.moved, bumped=st.bumped,
                   fallback=ra is not None and ra.fallback)
        self.tick += 1
        self.recorder.end_tick(self.tick)
        return states


def run_tick(core: WorldCore, due: Callable[[], None], gather: Callable[[], Mapping[str, RobotAction] | None],
             *, max_ticks: int, grace_ticks: int | None = None) -> bool:
    """One tick of a run, the same for every engine and clock: apply what is ``due`` now (scheduled
    kills and adds; a realtime clock first waits for the tick's time), stop if the run is
    :meth:`~WorldCore.over`, ``gather`` one action per live robot (None: stopped from outside), step.
    Returns whether a step was made (False: the run is over)."""
    due()
    if core.over(max_ticks, grace_ticks):
        return False
    actions = gather()
    if actions is None:
        return False
    core.step(actions)
    return True
