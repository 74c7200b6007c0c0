"""Physics ticks per second: robots random-walking on the paper plan (or an open 35 x 45 map).

``uv run python -m misc_world.bench.physics [--ticks N] [--robots 3,16,64]`` prints a table.
"""

from __future__ import annotations

import argparse
import random
import time

import numpy as np

from misc_mapstore.protocol.cells import STEPS
from misc_mapstore.protocol.messages import Action
from misc_world.engines.physics import PhysicsWorld
from misc_world.floorplan.plan import FloorPlan


def bench_plan() -> FloorPlan:
    """The paper's plan when the built-in loader has it, else an open 35 x 45 map."""
    try:
        from misc_world.floorplan import load

        return load("paper")
    except Exception:  # noqa: BLE001 - the built-in may not exist yet
        return FloorPlan(name="open-35x45", blocked=np.zeros((35, 45), dtype=bool), cell_size=20.0)


def bench_world(robots: int, plan: FloorPlan | None, rng: random.Random):
    """A PhysicsWorld on ``plan`` (default: the paper plan) with ``robots`` bodies: the map's marked
    starts first, then random free cells; ids "01", "02", ... with random headings."""
    plan = plan if plan is not None else bench_plan()
    world = PhysicsWorld(plan)
    free = [(r, c) for r in range(plan.rows) for c in range(plan.cols) if not plan.blocked[r, c]]
    starts = sorted(plan.starts.values())[:robots]
    pool = [c for c in free if c not in set(starts)]
    rng.shuffle(pool)
    starts += pool[: robots - len(starts)]
    states = {}
    for i, cell in enumerate(starts):
        name = f"{i + 1:02d}"
        states[name] = world.add_robot(name, cell, rng.randrange(4))
    return plan, world, states


def bench_physics(robots: int, ticks: int, plan: FloorPlan | None = None, seed: int = 0) -> dict:
    """Run ``ticks`` ticks of ``robots`` random walkers (forward-biased, turning at bumps).

    Returns ticks per second, physics steps per tick, moves and bumps per robot per tick, and the
    wall time.  Deterministic for a given seed (apart from the timing).
    """
    rng = random.Random(seed)
    plan, world, last = bench_world(robots, plan, rng)
    names = sorted(last)
    moves = bumps = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    for _ in range(ticks):
        actions: dict[str, Action] = {}
        for name in names:
            st = last[name]
            dr, dc = STEPS[st.heading]
            ahead = (st.cell[0] + dr, st.cell[1] + dc)
            if "front" in st.contacts or st.bumped or rng.random() < 0.15:
                actions[name] = rng.choice((Action.LEFT, Action.RIGHT))
            elif plan.is_free(ahead) or rng.random() < 0.1:
                actions[name] = Action.FORWARD
            else:
                actions[name] = Action.WAIT
        out = world.step(actions)
        for st in out.values():
            moves += st.moved
            bumps += st.bumped
        last.update(out)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "map": plan.name,
        "robots": robots,
        "ticks": ticks,
        "wall_s": wall,
        "cpu_s": cpu,
        "ticks_per_s": ticks / wall if wall > 0 else float("inf"),
        "ticks_per_cpu_s": ticks / cpu if cpu > 0 else float("inf"),
        "steps_per_tick": world.stats.physics_steps / max(ticks, 1),
        "moves_per_robot_tick": moves / max(ticks * robots, 1),
        "bumps_per_robot_tick": bumps / max(ticks * robots, 1),
        "unsettled": world.stats.unsettled,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ticks", type=int, default=300)
    ap.add_argument("--robots", default="3,16,64", help="comma-separated robot counts")
    args = ap.parse_args(argv)
    plan = bench_plan()
    print(f"physics ticks per second on {plan.name} ({plan.rows} x {plan.cols}), {args.ticks} ticks")
    print(f"{'robots':>6} {'ticks/s':>9} {'ticks/cpu-s':>11} {'steps/tick':>10} {'moves/r/t':>9} "
          f"{'bumps/r/t':>9} {'wall s':>7}")
    for k in (int(x) for x in args.robots.split(",")):
        r = bench_physics(k, args.ticks, plan)
        print(f"{k:>6} {r['ticks_per_s']:>9.0f} {r['ticks_per_cpu_s']:>11.0f} {r['steps_per_tick']:>10.1f} "
              f"{r['moves_per_robot_tick']:>9.2f} "
              f"{r['bumps_per_robot_tick']:>9.2f} {r['wall_s']:>7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
