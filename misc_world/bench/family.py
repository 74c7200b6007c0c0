"""misc-bench paper-family: how much of the paper run's figure is the plan, and how much is bumping?

The built-in ``paper`` plan is one reconstruction of the paper's section-5 environment; the paper gives its
size, rooms, doors and "a triangle and a few small boxes", not their exact coordinates.  This benchmark runs
MISC (grid engine, lockstep, in process; the physics world takes the same paths) on a seeded family of
paper-like plans: variant 0 is the built-in plan, the others move the triangle's apex and base corners
(the base on a cell border or off it), everything else as built in.  Each variant is run

- with its ground truth (``robot_truth``: a blocked move the robot at rest does not feel is found by a
  bump and a return), as ``misc-sim`` runs it;
- with every blocked move felt at rest (``felt`` = every blocked side, no bumps): the model of the paper's
  own grid simulation, where an obstacle cell beside a robot is in contact;
- by the offline baseline that knows the map (``misc_world.bench.offline``).

Per variant: coverable cells, repetition ((moves - N) / N), makespan / lower bound (ticks, turns counted;
LB = ceil((N - K) / K) moves), turns, bumps.  Then medians and means over the family and the ratios
bump / felt from the same run.
"""

from __future__ import annotations

import random
import statistics
from collections.abc import Sequence

from rich.console import Console
from rich.table import Table

from misc_world.bench.common import BenchError, Parser, command_line, fmt_pct, header, show_table, write_json

TRIANGLE = 8  # index of the triangle among paper_geometry()'s polygons


def variant_plans(n: int, seed: int = 7):
    """The family: ``n`` paper-like FloorPlans (the first is the built-in plan)."""
    import misc_world.floorplan.builtin as builtin
    from misc_world.floorplan.geometric import build_plan
    from misc_world.floorplan.plan import DEFAULT_CELL_SIZE, Geometry

    rng = random.Random(seed)
    geometry, starts = builtin.paper_geometry()
    out = []
    for i in range(n):
        if i == 0:
            tri = geometry.polygons[TRIANGLE]
        else:
            base = rng.choice([620.0, 640.0, rng.uniform(615.0, 645.0)])
            apex = (rng.uniform(440.0, 520.0), rng.uniform(370.0, 420.0))
            tri = (apex, (rng.uniform(730.0, 780.0), base), (rng.uniform(330.0, 380.0), base))
        polys = list(geometry.polygons)
        polys[TRIANGLE] = tuple(tri)
        g = Geometry(geometry.width, geometry.height, geometry.walls, tuple(polys))
        out.append(build_plan(g, DEFAULT_CELL_SIZE, starts, name=f"paper-{i}", source=f"paper-family:{i}"))
    return out


def felt_everywhere(plan):
    """The same plan with every blocked move felt at rest (no bump finds anything)."""
    import copy

    p = copy.copy(plan)
    p.felt = None
    p.bump_travel = {}
    p.bump_proofs = frozenset()
    return p


def _misc(plan, k: int, options: dict | None = None) -> dict:
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    rep = run(RunConfig(plan=plan, starts=resolve_starts(plan, k, {}), max_ticks=None,
                        planner_options=dict(options or {}))).report
    n = rep["coverable_cells"]
    lb = -(-(n - k) // k)
    robots = rep["robots"].values()
    return {"cells": n, "complete": bool(rep["complete"]),
            "repetition": (rep["total_moves"] - n) / n,
            "makespan": rep["makespan_ticks"], "mk_lb": (rep["makespan_ticks"] or 0) / lb,
            "turns": sum(r["turns"] for r in robots), "bumps": sum(r["bumps"] for r in robots)}


def _offline(plan, k: int) -> dict:
    from misc_world.bench.offline import offline_plan
    from misc_world.floorplan.starts import resolve_starts

    starts = resolve_starts(plan, k, {})
    res = offline_plan(plan, starts)
    n = res.cells
    lb = -(-(n - k) // k)
    return {"cells": n, "complete": bool(res.complete), "repetition": (res.total_moves - n) / n,
            "makespan": res.makespan, "mk_lb": res.makespan / lb, "turns": None, "bumps": 0}


def cmd_family(rest: Sequence[str], console: Console) -> int:
    ap = Parser(prog="misc-bench paper-family",
                description="MISC on a seeded family of paper-like plans (the triangle moved), with the "
                "plan's ground truth (bumps), with every blocked move felt, and the offline baseline.")
    ap.add_argument("--variants", type=int, default=12, help="plans in the family, the built-in first (default 12)")
    ap.add_argument("--robots", type=int, default=3, help="robots (default 3)")
    ap.add_argument("--seed", type=int, default=7, help="seed of the family (default 7)")
    ap.add_argument("--options", metavar="KEY=VALUE,...", default="",
                    help="planner keyword options for both MISC runs (as misc-bench team --variant)")
    ap.add_argument("--json", metavar="FILE", help="also write every figure as JSON")
    args = ap.parse_args(list(rest))
    from misc_world.bench.team import _check_options, parse_variant

    _, options = parse_variant("misc:" + args.options)
    _check_options(options)
    if args.variants < 1 or args.robots < 1:
        raise BenchError("misc-bench paper-family: --variants and --robots must be >= 1")
    command = command_line("paper-family", rest)
    prov = header(console, command)
    rows = []
    for i, plan in enumerate(variant_plans(args.variants, args.seed)):
        rows.append({"variant": i, "bump": _misc(plan, args.robots, options),
                     "felt": _misc(felt_everywhere(plan), args.robots, options),
                     "offline": _offline(plan, args.robots)})
    t = Table(title=f"Paper-like plans, K = {args.robots}: repetition / makespan÷LB (turns, bumps)")
    for col in ("variant", "cells", "MISC (bumps)", "MISC (all felt)", "offline (map known)"):
        t.add_column(col, justify="right")

    def cell(x: dict) -> str:
        extra = f" ({x['turns']}, {x['bumps']})" if x["turns"] is not None else ""
        return f"{fmt_pct(x['repetition'])} / {x['mk_lb']:.2f}{extra}" + ("" if x["complete"] else " INCOMPLETE")

    for r in rows:
        t.add_row(str(r["variant"]) + (" (built-in)" if r["variant"] == 0 else ""), str(r["bump"]["cells"]),
                  cell(r["bump"]), cell(r["felt"]), cell(r["offline"]))
    summary = {}
    for key in ("bump", "felt", "offline"):
        reps = [r[key]["repetition"] for r in rows]
        mks = [r[key]["mk_lb"] for r in rows]
        summary[key] = {"repetition_median": statistics.median(reps), "repetition_mean": statistics.mean(reps),
                        "repetition_max": max(reps), "mk_lb_median": statistics.median(mks),
                        "mk_lb_mean": statistics.mean(mks), "complete": sum(r[key]["complete"] for r in rows)}
    show_table(console, t, command)
    s = Table(title=f"Over the {len(rows)} plans")
    for col in ("solver", "complete", "repetition median", "mean", "max", "makespan÷LB median", "mean"):
        s.add_column(col, justify="right" if col != "solver" else "left")
    for key, label in (("bump", "MISC, ground truth (bumps)"), ("felt", "MISC, every blocked move felt"),
                       ("offline", "offline, map known")):
        x = summary[key]
        s.add_row(label, f"{x['complete']}/{len(rows)}", fmt_pct(x["repetition_median"]), fmt_pct(x["repetition_mean"]),
                  fmt_pct(x["repetition_max"]), f"{x['mk_lb_median']:.3f}", f"{x['mk_lb_mean']:.3f}")
    b, f = summary["bump"], summary["felt"]
    turns_b = sum(r["bump"]["turns"] for r in rows)
    turns_f = sum(r["felt"]["turns"] for r in rows)
    note = (f"bumps / felt: repetition median x{b['repetition_median'] / f['repetition_median']:.2f}, "
            f"makespan÷LB median x{b['mk_lb_median'] / f['mk_lb_median']:.3f}, turns x{turns_b / turns_f:.2f}"
            if f["repetition_median"] > 0 else "")
    show_table(console, s, command, note)
    write_json(args.json, {"command": command, "provenance": prov, "robots": args.robots, "options": options,
                           "rows": rows,
                           "summary": summary, "turns": {"bump": turns_b, "felt": turns_f}})
    return 0
