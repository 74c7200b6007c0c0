"""``_Ctx.robot_cells`` from the tick's ``_Index.occ_sets`` (built once a tick) is the set the pass over
``occ`` gives: every cell with an entry of another robot that does not leave it in our heading."""

from __future__ import annotations

import random

from misc_agent.planner import Others, Planner
from misc_agent.planner.context import _Ctx
from misc_mapstore.protocol.lattice import Grid
from misc_mapstore.protocol.messages import Announce


def test_robot_cells_equal_the_pass_over_occ():
    rng = random.Random(10)
    rows = cols = 9
    grid = Grid(rows, cols)
    for trial in range(150):
        ann = {}
        for k in range(rng.randrange(1, 9)):
            rid = str(k + 1)
            cell = (rng.randrange(rows), rng.randrange(cols))
            h = rng.randrange(4)
            moving = rng.random() < 0.5
            target = (cell[0] + rng.choice((-1, 0, 1)), cell[1]) if rng.random() < 0.8 else None
            ann[rid] = Announce(rid, (0, k), cell, target, h, rng.choice(("online", "waiting")), moving, None)
        others = Others(ann, frozenset())
        ix = others.index()
        for me in (*ann, "99"):
            for h in range(4):
                p = Planner(me, rows, cols, start=(0, 0))
                p.heading = h
                ctx = _Ctx(p, grid, others, frozenset())
                want = {n for n, lst in ix.occ.items() if any(rid != me and hh != h for rid, hh in lst)}
                assert ctx.robot_cells == want, (trial, me, h)
                assert all(ctx.is_robot(n) == (n in want) for n in ix.occ)
