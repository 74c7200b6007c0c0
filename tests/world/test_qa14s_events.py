"""QA session 14 (qa14s): every action the planner makes on a larger map goes over the wire.

Found on a 9,080-cell map of rooms with 8 robots (distributed, lockstep): robot 5 closed 17 GATEs in one
tick (a dead end that pops every GATE whose sides others covered), its action carried 17 events, and the
codec's limit of 16 refused it as malformed in the world (and the store); the world heard nothing from
it, failed it at its deadline ('missed the 2.0s deadline') and the run went another way than
``--engine grid``'s (makespan 1,787 against 1,664 ticks)."""

from __future__ import annotations

import collections

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.messages import ActionMsg, Announce
from misc_world.floorplan import mapgen
from misc_world.floorplan.starts import resolve_starts
from misc_world.launch import inprocess


def _action(events: tuple[str, ...], rows: int, cols: int) -> ActionMsg:
    ann = Announce("5", (0, 0), (rows - 1, cols - 1), None, 0, "online")
    return ActionMsg("5", 1243, "wait", 7, ann, False, events, ())


def test_the_busiest_action_of_a_run_of_rooms_is_taken_by_the_codec():
    plan = mapgen.random_map(5, "rooms", 80, 80)  # 18 GATEs closed by one robot in one tick, at K = 4
    res = inprocess.run(inprocess.RunConfig(plan=plan, starts=resolve_starts(plan, 4), max_ticks=None))
    assert res.report["complete"]
    per_action = collections.defaultdict(list)  # (tick, robot) -> the planner's events of that action
    for e in res.report["events"]:
        if e["event"] in ("gate-set", "gate-closed"):
            per_action[(e["tick"], e["robot"])].append(f"{e['event']} {e['cell'][0]},{e['cell'][1]}")
        elif e["event"] == "hand-over":
            per_action[(e["tick"], e["robot"])].append("hand-over")
    busiest = max(per_action.values(), key=len)
    assert len(busiest) > 16, "the run no longer has an action of more than 16 events: pick another map"
    msg = _action(tuple(busiest), plan.rows, plan.cols)
    assert wire.decode(wire.encode(msg), ActionMsg, rows=plan.rows, cols=plan.cols) == msg


def test_an_action_closing_thousands_of_gates_round_trips():
    # a robot alone on a large plan of rooms can hold a GATE for every door it passed
    events = tuple(f"gate-closed {i // 1000},{i % 1000}" for i in range(4000))
    msg = _action(events, 1000, 1000)
    assert wire.decode(wire.encode(msg), ActionMsg, rows=1000, cols=1000) == msg
