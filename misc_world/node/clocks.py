"""The world's clocks: when a tick runs.  Both run each tick through
:func:`misc_world.core.world.run_tick` (the in-process engine's function too).

- lockstep (default): each tick publishes every live robot's ``Observation`` on
  ``misc/R/robot/<id>/obs`` and then the ``Tick`` on ``misc/R/tick`` (an agent holds its observation
  and wakes once, for the Tick), gathers one ``ActionMsg`` per robot
  (matched by tick number), re-sends the observation to a robot that is late (every ``RESEND_S``,
  lost-message safety) and fails a robot still silent after ``--deadline`` seconds (its first tick gets
  ``FIRST_TICK_GRACE_S`` more: its replica syncs first).  While the world's own router link is down the
  clock stops and nobody is blamed; nor is anybody while the router does not answer (frozen, its link
  still up: ``deadline_may_blame``).  An ``add`` with ``?hold=S`` stops the clock until that robot joins.
- realtime (``--clock realtime --rtf X``): a tick every ``TICK_SECONDS / X`` seconds applies every
  robot's latest action for its latest observation (a robot that sent nothing waits); a robot gets a
  new observation after each action applied, so agents act asynchronously; a robot that has not acted
  on its observation gets it again every ``min(RESEND_S, --deadline / 4)`` (lost-message safety).

The run starts when ``--robots K`` robots have joined (K = 0: as soon as the first one joins); a robot
scheduled to be added (``ctl add`` with ``?at=T``) is not one of the K, nor one whose agent went before
the start (until it asks for its body again).
``MISC_WORLD_TICK_TIMES=FILE`` (benchmarks): the lockstep's per-tick timings written there as JSON.
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path
from typing import Any

from misc_world.core.world import TICK_SECONDS, RobotAction, run_tick

log = logging.getLogger("misc.world")

RESEND_S = 0.5  # re-send a late robot's observation this often
FIRST_TICK_GRACE_S = 5.0  # extra lockstep deadline for a robot's first action (its replica syncs first)
TICK_TIMES_ENV = "MISC_WORLD_TICK_TIMES"  # benchmarks: lockstep per-tick timings (JSON) written to this file

WorldNode = Any  # misc_world.node.node.WorldNode, which imports this module: the clocks drive it


def wait_for_start(node: WorldNode) -> None:
    while not node.stop_event.is_set():
        node.pump(0.1)
        node.progress()
        n = len(node.core.slots)
        # --robots K counts the robots of the start: one scheduled to be added (ctl add ?at=T, misc-sim
        # --add ID@T) that joins before the start is not one of them (it joined robot 2's place, which
        # then never came, when misc-sim started --add 3@0 at once)
        # a robot lost before the start (held, Membership.fail_lost) is not one of them until it is back
        initial = sum(1 for r in node.core.slots if r not in node.add_at and r not in node.core.held)
        if (node.opts.robots > 0 and initial >= node.opts.robots) or (node.opts.robots <= 0 and n > 0):
            node.started = True
            node.t_start = time.monotonic()
            if node.max_ticks is None:
                node.max_ticks = node.core.recorder.default_max_ticks()
            log.info("run %s starts with %d robots", node.opts.run, n)
            return


def wait_holds(node: WorldNode) -> None:
    """Lockstep: an ``add`` with ``?hold=S`` stops the clock until that robot joins (at most S s)."""
    while node.holds and not node.stop_event.is_set():
        now = time.monotonic()
        for rid, until in list(node.holds.items()):
            if rid in node.core.slots or now > until:
                if rid not in node.core.slots:
                    log.info("robot %s did not join within its hold; the clock goes on", rid)
                del node.holds[rid]
        if node.holds:
            node.pump(0.05)
            node.progress()


def run_lockstep(node: WorldNode) -> None:
    core = node.core
    times: list[tuple[int, float, float, float]] = []  # (robots, obs sent, all actions in, stepped)
    tick: dict[str, float] = {}

    def due() -> None:
        node.run_schedule()
        t = time.monotonic()
        wait_holds(node)
        tick["hold"] = time.monotonic() - t

    def gather() -> dict[str, RobotAction] | None:
        """Every live robot's action for this tick (the barrier), or None when the world stops."""
        barrier = set(core.live())
        node.pending = {}
        tick["robots"], tick["pub"] = len(barrier), time.perf_counter()
        # the observations first, then the Tick: an agent holds its observation without waking and
        # wakes once, for the Tick, to take both in and act (the Tick first woke every agent twice)
        for rid in barrier:
            node.publish_obs(rid)
        node.publish_tick()
        t0 = time.monotonic()
        # held up since the last tick's actions came in (frozen while it stepped or sent this tick's messages):
        # said as when frozen while it waits for actions; before, such a freeze went unsaid
        gap = t0 - tick.get("done", t0) - tick.get("hold", 0.0)
        if gap > node.opts.deadline:
            node.own_stall(gap)
        paused = 0.0
        last = t0
        while not node.stop_event.is_set():
            now = time.monotonic()
            if now - last > node.opts.deadline:  # this process was held up itself (SIGSTOP, a host that
                paused += now - last             # hung): the robots' actions wait unread in its queue
                node.own_stall(now - last)
                node.pump(0.05)
                last = now = time.monotonic()
            last = now
            barrier &= set(core.live())
            # our router is gone: the clock stops, nobody is blamed; asked before the barrier is judged
            # complete, as the actions still come in over direct links (misc-sim) with no store to take them
            if not node.connected():
                paused = now - t0
                node.pump(0.05)
                continue
            missing = barrier - node.pending.keys()
            if not missing:
                break
            late = [r for r in missing if now - node.obs_sent_at.get(r, 0.0) >= RESEND_S]
            if late:
                for r in sorted(late):
                    node.resend_obs(r)
                node.publish_tick()
            waited = now - t0 - paused
            if waited > node.opts.deadline and node.link_up_for() > node.opts.deadline:
                # a robot's first tick gets FIRST_TICK_GRACE_S more (its replica is still syncing)
                late = [r for r in sorted(missing)
                        if r in node.acted or waited > node.opts.deadline + FIRST_TICK_GRACE_S]
                if late and not node.deadline_may_blame():  # a frozen router, not a frozen robot
                    late = []
                for r in late:
                    log.info("robot %s missed the %.1fs deadline at tick %d", r, node.opts.deadline, core.tick)
                    node.fail_lost(r, "deadline")
                if late:
                    continue
            node.pump(min(RESEND_S, max(0.02, node.opts.deadline - waited)))
            node.progress()
        if node.stop_event.is_set():
            return None
        tick["in"] = time.perf_counter()
        tick["done"] = time.monotonic()
        return node.take_actions()

    while not node.stop_event.is_set() and run_tick(core, due, gather, max_ticks=node.max_ticks or 0):
        node.stepped()
        node.progress()
        times.append((int(tick["robots"]), tick["pub"], tick["in"], time.perf_counter()))
    _write_tick_times(times)


def fail_silent(node: WorldNode, now: float) -> None:
    """Realtime clock: a live robot that has not acted for ``--deadline`` seconds, since its last action
    and since its newest observation was sent (its first action: ``FIRST_TICK_GRACE_S`` more) is lost, as a lockstep one that misses its tick (issue 11 item 6: a body
    nobody drives never holds the run; a link cut longer than the deadline always counts)."""
    last, node._silent_checked = node._silent_checked, now
    if last is not None and now - last > node.opts.deadline + TICK_SECONDS / node.opts.rtf:
        node.own_stall(now - last)  # this process was held up itself: the robots' actions wait unread
        node._connected_since = now  # a whole deadline from now, as after a link cut
        return
    if not node.connected() or node._connected_since is None or \
            now - node._connected_since <= node.opts.deadline:
        return  # our own link is (was just) down: nobody is blamed
    silent = []
    for rid in sorted(node.core.live()):
        since = node.acted_at.get(rid)
        limit = node.opts.deadline
        if rid not in node.acted or since is None:
            since = max(node.joined_at.get(rid, now), node.t_start)
            limit += FIRST_TICK_GRACE_S
        else:
            # counted from its newest observation too: it cannot act before that came.  Before, the wait for
            # the next tick counted against it, and --deadline under the tick's period (--rtf 1 --deadline 0.3)
            # failed every robot at tick 1 ("silent for 0.5s"; tests/process/test_qa14r_realtime.py)
            since = max(since, node.obs_new_at.get(rid, since))
        if now - since > limit:
            silent.append((rid, now - since, limit))
    if not silent:
        node._blame_ok_since = None
        return
    if not node.deadline_may_blame():  # a frozen router, not frozen robots
        node._blame_ok_since = None
        return
    # the router answers: blamed only once it has answered for two re-sends' time, so that what it held up
    # comes first (their observations, then the actions).  Before, a router thawed just then (the store
    # frozen 2.6 s under --deadline 2) answered the probe at once, and every robot was failed though its
    # actions had only been held up in it (tests/process/test_qa14r_realtime.py)
    t = time.monotonic()
    if node._blame_ok_since is None:
        node._blame_ok_since = t
    if t - node._blame_ok_since < min(2 * RESEND_S, node.opts.deadline / 2):
        return
    for rid, quiet, limit in silent:
        log.info("robot %s silent for %.1fs (deadline %.1fs) at tick %d", rid, quiet, limit, node.core.tick)
        node.fail_lost(rid, "deadline")


def run_realtime(node: WorldNode) -> None:
    core = node.core
    period = TICK_SECONDS / node.opts.rtf
    # a silent robot's observation is sent again this often, well within its --deadline: an observation
    # lost (sent while the agent's link to a restarted store was not back yet) is then re-sent in time.
    # Before: after 4 x RESEND_S = 2 s, the default deadline itself, so the robot was failed in the very
    # tick of the re-send (tests/process/test_qa14r_realtime.py).  An agent that has acted on it already
    # answers a duplicate with its action again; the world ignores that one.
    resend_s = min(RESEND_S, node.opts.deadline / 4)
    for rid in core.live():
        node.publish_obs(rid)
    node.publish_tick()
    next_t = time.monotonic() + period

    def due() -> None:
        """The tick's time comes (unless the run is over already), then what is scheduled for it.  While
        our router is gone the clock stops, as the lockstep one does: no robot could act, and the run
        would tick on to --max-ticks with nobody able to cover a cell."""
        while not node.stop_event.is_set() and not core.over(node.max_ticks or 0):
            if not node.connected():  # the membership says so, in one line (and when it is back)
                node.pump(0.05)
                continue
            now = time.monotonic()
            if now >= next_t:
                # what came meanwhile is handled at every tick, however short its period: at --rtf 1e12
                # the clock never waited, so no action, spawn or ctl query was ever handled (20,000 ticks,
                # no move, misc-ctl status unanswered)
                node.pump(0.0)
                if not node.connected():
                    # the link went down while that was handled (the membership has just said so): no tick
                    # now; before, one was stepped with the router gone (the line 'down at tick 20', then
                    # 'back at tick 21': test_realtime_clock_stops_while_the_store_router_is_down, under load)
                    continue
                break
            node.pump(next_t - now)
        node.run_schedule()

    acted: set[str] = set()

    def gather() -> dict[str, RobotAction] | None:
        """Each live robot's latest action (a robot that sent none waits)."""
        if node.stop_event.is_set():
            return None
        actions = node.take_actions()
        acted.clear()
        acted.update(actions)
        return actions

    while not node.stop_event.is_set() and run_tick(core, due, gather, max_ticks=node.max_ticks or 0):
        node.stepped()
        live = set(core.live())
        now = time.monotonic()
        for rid in sorted(live):
            if rid in acted or rid not in node.expect:
                node.publish_obs(rid)
            elif now - node.obs_sent_at.get(rid, 0.0) >= resend_s:
                node.resend_obs(rid)  # lost-message safety: same observation again
        node.publish_tick()
        node.progress()
        fail_silent(node, now)
        next_t += period
        if next_t < time.monotonic() - period:
            next_t = time.monotonic() + period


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


CLOCKS = {"lockstep": run_lockstep, "realtime": run_realtime}  # --clock NAME -> the loop that runs the ticks
