"""misc-bench team: does a bigger team finish proportionally sooner?

MISC with K = 1, 2, 3, 4, 8, 16 robots (``--robots``) on the built-in maps and on seeded random maps
of the office, cave, maze and warehouse-aisle kinds (``misc_world.floorplan.mapgen.TEAM_KINDS``), sized so
that every robot still has several hundred cells at K = 16.  Grid engine, lockstep, in process.

Per map and K: complete, repetition (the paper's (summed moves - cells) / cells), makespan (ticks until every
coverable cell is covered, turns included), makespan / lower bound (ceil((cells - K) / K) moves),
speed-up over the same map's K = 1 makespan, efficiency = speed-up / K, idle ticks (robot-ticks
before the makespan with no work of its own: waiting for work, done or stopped) and waiting ticks
(robot-ticks before the makespan spent waiting at work, behind another robot).  Means per K over the
random maps and over the built-ins.

Beside MISC, the offline baseline (``misc_world.bench.offline``): the map known in advance, the free cells
divided into K connected balanced regions grown from the same starts, each covered by a greedy
boustrophedon-like path; the same metric definitions (its makespan counts turns as MISC's does,
robots do not meet one another).

``--variant NAME:KEY=VALUE,...`` (repeatable) runs planner variants side by side in one invocation
(planner keyword options, e.g. ``--variant before:team_rules=0``); the default is one variant
``misc`` with the planner's defaults.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor

from rich.console import Console
from rich.table import Table

from misc_world.bench.common import (
    BenchError,
    Parser,
    auto_max_ticks,
    command_line,
    header,
    int_list,
    map_list,
    show_table,
    write_json,
)

DEFAULT_ROBOTS = "1,2,3,4,8,16"
QUICK_ROBOTS = "1,2,3,4,8"
DEFAULT_RANDOM = 40
QUICK_RANDOM = 8
# random map sizes (rows, cols) by kind: about 3,300 free cells (K = 16: some 200 cells a robot,
# K = 8: 400); quick: about 700
SIZES = {"office": (62, 84), "cave": (77, 77), "maze": (77, 77), "warehouse": (49, 91)}
QUICK_SIZES = {"office": (28, 38), "cave": (38, 38), "maze": (37, 37), "warehouse": (24, 44)}
FIRST_SEED = 1000


# -- maps ----------------------------------------------------------------------------------------


def map_specs(n_random: int, quick: bool, builtins: Sequence[str] | None, first_seed: int = FIRST_SEED) -> list[tuple]:
    """("builtin", name) and ("random", kind, seed, rows, cols) specs; the random kinds take turns.
    Sizes vary by up to 10% a side with the seed (the same seed, the same map)."""
    from misc_world.floorplan import builtin_names
    from misc_world.floorplan.mapgen import TEAM_KINDS

    sizes = QUICK_SIZES if quick else SIZES
    specs: list[tuple] = [("builtin", n) for n in (builtin_names() if builtins is None else builtins)]
    for i in range(n_random):
        kind = TEAM_KINDS[i % len(TEAM_KINDS)]
        seed = first_seed + i
        r, c = sizes[kind]
        dr = (seed * 7919) % 11 - 5  # deterministic -5..5 percent
        dc = (seed * 104729) % 11 - 5
        specs.append(("random", kind, seed, max(8, round(r * (1 + dr / 100))), max(8, round(c * (1 + dc / 100)))))
    return specs


def spec_name(spec: tuple) -> str:
    return spec[1] if spec[0] == "builtin" else f"{spec[1]}-{spec[2]}"


def load_spec(spec: tuple):
    if spec[0] == "builtin":
        from misc_world.floorplan import load

        return load(spec[1])
    from misc_world.floorplan.mapgen import random_map

    return random_map(spec[2], spec[1], spec[3], spec[4])


# -- tasks (top level: the process pool runs them) -----------------------------------------------


def misc_team_task(spec: tuple, k: int, variant: str, options: dict, policy: str, max_ticks: int | None) -> dict:
    """One MISC run; idle and waiting robot-ticks counted up to the makespan."""
    from misc_mapstore.protocol.messages import Phase
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    idle_phases = {Phase.WAITING.value, Phase.DONE.value, Phase.STOPPED.value}
    out: dict = {"map": spec_name(spec), "source": spec[0], "kind": spec[1] if spec[0] == "random" else "built-in",
                 "k": k, "variant": variant, "solver": variant}
    try:
        plan = load_spec(spec)
        starts = resolve_starts(plan, k, {})
        mt = max_ticks or auto_max_ticks(int((~plan.blocked).sum()), plan.rows, plan.cols)
        counts = {"idle": 0, "waiting": 0}
        last_waits: dict[str, int] = {}

        def hook(tick, core, grid, planners) -> None:
            if core.recorder.makespan is not None:
                return
            for rid, rec in core.recorder.robots.items():
                p = planners.get(rid)
                if p is None:
                    continue
                if rec.status != "running" or p.phase in idle_phases:
                    counts["idle"] += 1
                elif rec.waits != last_waits.get(rid, 0):
                    counts["waiting"] += 1
                last_waits[rid] = rec.waits

        t0 = time.perf_counter()
        rep = run(RunConfig(plan=plan, starts=starts, map_name=out["map"], policy=policy, max_ticks=mt,
                            planner_options=dict(options)), on_tick=hook).report
        wall = time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001 - a broken run is a row of the table, not a crash
        out["error"] = f"{type(e).__name__}: {e}"
        return out
    out.update({"cells": rep["coverable_cells"], "complete": bool(rep["complete"]),
                "total_moves": rep["total_moves"],
                # the paper's figure, (moves - N) / N, as the targets and the offline baseline use it
                "repetition": (rep["total_moves"] - rep["coverable_cells"]) / max(1, rep["coverable_cells"]),
                "makespan": rep["makespan_ticks"], "lower_bound": rep["lower_bound_moves"],
                "idle": counts["idle"], "waiting": counts["waiting"], "wall_s": round(wall, 3)})
    return out


def offline_team_task(spec: tuple, k: int) -> dict:
    """The offline baseline (map known) from the same starts."""
    from misc_world.bench.offline import offline_plan
    from misc_world.floorplan.starts import resolve_starts

    out: dict = {"map": spec_name(spec), "source": spec[0], "kind": spec[1] if spec[0] == "random" else "built-in",
                 "k": k, "variant": "offline", "solver": "offline"}
    try:
        plan = load_spec(spec)
        starts = resolve_starts(plan, k, {})
        t0 = time.perf_counter()
        res = offline_plan(plan, starts)
        wall = time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001
        out["error"] = f"{type(e).__name__}: {e}"
        return out
    n = res.cells
    out.update({"cells": n, "complete": res.complete, "total_moves": res.total_moves,
                "repetition": (res.total_moves - n) / n if n else 0.0, "makespan": res.makespan,
                "lower_bound": max(0, math.ceil((n - k) / k)), "idle": res.idle, "waiting": 0,
                "region_sizes": res.region_sizes, "wall_s": round(wall, 3)})
    return out


def _call(spec: tuple) -> dict:
    fn, args = spec
    return fn(*args)


def run_bounded(tasks: list[tuple], jobs: int, cost: Sequence[float]) -> list[dict]:
    """Run tasks in ``jobs`` worker processes (the dearest first, for balance); results in task order."""
    import sys

    order = sorted(range(len(tasks)), key=lambda i: -cost[i])
    out: list[dict | None] = [None] * len(tasks)
    show = sys.stderr.isatty()
    if jobs <= 1:
        for n, i in enumerate(order):
            out[i] = _call(tasks[i])
            if show:
                print(f"\rteam {n + 1}/{len(tasks)}", end="", file=sys.stderr, flush=True)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for n, (i, r) in enumerate(zip(order, ex.map(_call, [tasks[i] for i in order]), strict=True)):
                out[i] = r
                if show:
                    print(f"\rteam {n + 1}/{len(tasks)}", end="", file=sys.stderr, flush=True)
    if show:
        print("\r" + " " * 30 + "\r", end="", file=sys.stderr, flush=True)
    return [r for r in out if r is not None]


# -- figures -------------------------------------------------------------------------------------


def add_speedups(rows: list[dict]) -> None:
    """speed-up over the same map and solver's K = 1 makespan, and efficiency = speed-up / K."""
    base = {(r["map"], r["solver"]): r["makespan"] for r in rows if r["k"] == 1 and r.get("makespan")}
    for r in rows:
        b = base.get((r["map"], r["solver"]))
        mk = r.get("makespan")
        r["mk_lb"] = mk / r["lower_bound"] if mk and r.get("lower_bound") else None
        r["speedup"] = b / mk if b and mk else None
        r["efficiency"] = r["speedup"] / r["k"] if r["speedup"] else None
        slots = r["k"] * mk if mk else None
        r["idle_share"] = r["idle"] / slots if slots else None
        r["waiting_share"] = r["waiting"] / slots if slots else None


def summarise(rows: list[dict], source: str) -> list[dict]:
    """Means per solver and K over the maps of ``source`` ('random' or 'builtin')."""
    out = []
    keys = sorted({(r["solver"], r["k"]) for r in rows if r["source"] == source},
                  key=lambda sk: (_solver_order(sk[0]), sk[1]))
    for solver, k in keys:
        rs = [r for r in rows if r["source"] == source and r["solver"] == solver and r["k"] == k and "error" not in r]
        if not rs:
            continue

        def mean(key: str, rs: list[dict] = rs) -> float | None:
            vals = [r[key] for r in rs if r.get(key) is not None]
            return statistics.fmean(vals) if vals else None

        out.append({"source": source, "solver": solver, "k": k, "maps": len(rs),
                    "complete": sum(bool(r["complete"]) for r in rs), "repetition": mean("repetition"),
                    "mk_lb": mean("mk_lb"), "speedup": mean("speedup"), "efficiency": mean("efficiency"),
                    "idle_share": mean("idle_share"), "waiting_share": mean("waiting_share"),
                    "wall_s": sum(r.get("wall_s", 0.0) for r in rs)})
    return out


def _solver_order(solver: str) -> tuple:
    return (1, solver) if solver == "offline" else (0, solver)


# -- command -------------------------------------------------------------------------------------


def _parser():

    ap = Parser(prog="misc-bench team", description="MISC with more robots: makespan, speed-up, efficiency, "
                 "repetition, idle and waiting ticks on the built-ins and seeded random maps, beside an "
                 "offline baseline that knows the map.")
    ap.add_argument("--robots", default=None, help=f"robot counts (default {DEFAULT_ROBOTS}; --quick {QUICK_ROBOTS})")
    ap.add_argument("--random", type=int, default=None, help=f"how many seeded random maps (default {DEFAULT_RANDOM}; "
                    f"--quick {QUICK_RANDOM}); kinds office, cave, maze, warehouse in turn")
    ap.add_argument("--seed", type=int, default=FIRST_SEED, help=f"seed of the first random map (default {FIRST_SEED})")
    ap.add_argument("--maps", default="all", help="built-in maps (comma-separated, 'all' or 'none'; default all)")
    ap.add_argument("--quick", action="store_true", help="small maps, fewer of them, K up to 8")
    ap.add_argument("--policy", default="rejoin", choices=("rejoin", "paper"), help="planner policy (default rejoin)")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                    help="a planner variant (planner keyword options); repeatable, side by side")
    ap.add_argument("--no-offline", action="store_true", help="skip the offline baseline")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2, at most 2: the machine is shared)")
    ap.add_argument("--max-ticks", type=int, default=None, help="tick bound of a run (default 10 x cells + ...)")
    ap.add_argument("--per-map", action="store_true", help="print the per-map table (always in --json)")
    ap.add_argument("--json", metavar="FILE", help="also write every figure as JSON")
    return ap


def parse_variant(text: str) -> tuple[str, dict]:
    """``NAME:KEY=VALUE,KEY=VALUE`` -> (name, options); values int, float, true/false, or a word."""

    name, _, rest = text.partition(":")
    name = name.strip()
    if not name or name == "offline":
        raise BenchError(f"--variant {text!r}: expected NAME:KEY=VALUE,... (NAME not 'offline')")
    opts: dict = {}
    for part in filter(None, (p.strip() for p in rest.split(","))):
        key, eq, val = part.partition("=")
        if not eq or not key.strip():
            raise BenchError(f"--variant {text!r}: expected KEY=VALUE, got {part!r}")
        v: object
        low = val.strip().lower()
        if low in ("true", "false"):
            v = low == "true"
        else:
            try:
                v = int(val)
            except ValueError:
                try:
                    v = float(val)
                except ValueError:
                    v = val.strip()  # a word (e.g. trip_price=count)
        opts[key.strip()] = v
    return name, opts


def _check_options(opts: dict) -> None:
    import inspect

    from misc_agent.planner import Planner

    known = set(inspect.signature(Planner.__init__).parameters) - {"self", "robot", "rows", "cols", "start", "policy"}
    bad = sorted(set(opts) - known)
    if bad:
        raise BenchError(f"--variant: unknown planner option(s) {', '.join(bad)} (known: {', '.join(sorted(known))})")


def _task_cost(spec: tuple, k: int) -> float:
    if spec[0] == "builtin":
        return 1.0
    area = spec[3] * spec[4]
    return area * (1 + k / 4) * (3.0 if spec[1] == "maze" else 1.0)


def cmd_team(rest: Sequence[str], console: Console) -> int:

    args = _parser().parse_args(list(rest))
    ks = int_list(args.robots or (QUICK_ROBOTS if args.quick else DEFAULT_ROBOTS), "--robots")
    if 1 not in ks:
        ks = [1, *ks]  # the speed-up needs K = 1
    n_random = args.random if args.random is not None else (QUICK_RANDOM if args.quick else DEFAULT_RANDOM)
    if n_random < 0:
        raise BenchError("--random must be >= 0")
    if not 1 <= args.jobs <= 2:
        raise BenchError("--jobs: 1 or 2 (the machine is shared)")
    builtins = [] if args.maps == "none" else map_list(args.maps)
    if args.quick and args.maps == "all":
        builtins = ["paper", "gates", "cave", "maze"]
    variants = [parse_variant(v) for v in args.variant] or [("misc", {})]
    if len({n for n, _ in variants}) != len(variants):
        raise BenchError("--variant: names must differ")
    for _, opts in variants:
        _check_options(opts)
    command = command_line("team", rest)
    prov = header(console, command)
    t_start = time.perf_counter()

    specs = map_specs(n_random, args.quick, builtins, args.seed)
    tasks, cost = [], []
    for spec in specs:
        for k in ks:
            for name, opts in variants:
                tasks.append((misc_team_task, (spec, k, name, opts, args.policy, args.max_ticks)))
                cost.append(_task_cost(spec, k))
            if not args.no_offline:
                tasks.append((offline_team_task, (spec, k)))
                cost.append(_task_cost(spec, 1) / 10)
    rows = run_bounded(tasks, args.jobs, cost)
    add_speedups(rows)
    wall = time.perf_counter() - t_start

    solvers = [n for n, _ in variants] + ([] if args.no_offline else ["offline"])
    if args.per_map:
        _per_map_table(console, command, rows, solvers)
    summaries = []
    for source, title in (("random", f"{n_random} random maps (office, cave, maze, warehouse)"),
                          ("builtin", f"{len(builtins)} built-in maps")):
        s = summarise(rows, source)
        summaries += s
        if s:
            _summary_table(console, command, s, title, args.policy)
    errors = [r for r in rows if "error" in r]
    incomplete = [r for r in rows if "error" not in r and not r["complete"]]
    for r in errors:
        console.print(f"[red]error[/red] {r['solver']} {r['map']} K={r['k']}: {r['error']}")
    for r in incomplete:
        console.print(f"[red]incomplete[/red] {r['solver']} {r['map']} K={r['k']}")
    cells = [r["cells"] for r in rows if r["source"] == "random" and r["k"] == max(ks) and "cells" in r]
    if cells:
        console.print(f"random maps: {min(cells):,} to {max(cells):,} coverable cells "
                      f"({min(cells) // max(ks):,} to {max(cells) // max(ks):,} a robot at K = {max(ks)})", style="dim")
    console.print(f"total wall time {wall:.1f} s ({args.jobs} worker processes)", style="dim")
    write_json(args.json, {"command": command, "provenance": prov, "wall_s": wall, "robots": ks,
                            "policy": args.policy, "variants": {n: o for n, o in variants},
                            "maps": [spec_name(s) for s in specs], "runs": rows, "summary": summaries})
    return 0 if not errors else 1


def _f(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def _summary_table(console: Console, command: str, summary: list[dict], title: str, policy: str) -> None:

    t = Table(title=f"Team speed, means over {title} (policy {policy})")
    for c in ("solver", "K", "maps", "complete", "repetition", "makespan / LB", "speed-up", "efficiency",
              "idle", "waiting", "run s"):
        t.add_column(c, justify="left" if c == "solver" else "right")
    for s in summary:
        t.add_row(s["solver"], str(s["k"]), str(s["maps"]), f"{s['complete']}/{s['maps']}",
                  _f(None if s["repetition"] is None else 100 * s["repetition"], ".1f") + "%",
                  _f(s["mk_lb"], ".2f"), _f(s["speedup"], ".2f"), _f(s["efficiency"], ".2f"),
                  _f(None if s["idle_share"] is None else 100 * s["idle_share"], ".1f") + "%",
                  _f(None if s["waiting_share"] is None else 100 * s["waiting_share"], ".1f") + "%",
                  f"{s['wall_s']:.0f}")
    show_table(console, t, command, "idle / waiting: share of K x makespan robot-ticks; LB = ceil((cells - K) / K)")


def _per_map_table(console: Console, command: str, rows: list[dict], solvers: list[str]) -> None:

    t = Table(title="Team speed per map and K")
    for c in ("map", "cells", "K", "solver", "complete", "moves", "repetition", "makespan", "LB", "mk / LB",
              "speed-up", "eff.", "idle", "waiting", "s"):
        t.add_column(c, justify="left" if c in ("map", "solver") else "right")
    rank = {s: i for i, s in enumerate(solvers)}
    for r in sorted(rows, key=lambda r: (r["source"] != "builtin", r["map"], r["k"], rank.get(r["solver"], 99))):
        if "error" in r:
            t.add_row(r["map"], "", str(r["k"]), r["solver"], f"[red]error: {r['error']}[/red]")
            continue
        t.add_row(r["map"], str(r["cells"]), str(r["k"]), r["solver"], "yes" if r["complete"] else "[red]NO[/red]",
                  f"{r['total_moves']:,}", f"{100 * r['repetition']:.1f}%", _f(r["makespan"], ",d"),
                  str(r["lower_bound"]), _f(r["mk_lb"], ".2f"), _f(r["speedup"], ".2f"), _f(r["efficiency"], ".2f"),
                  f"{r['idle']:,}", f"{r['waiting']:,}", f"{r['wall_s']:.1f}")
    show_table(console, t, command)


__all__ = ["cmd_team", "map_specs", "misc_team_task", "offline_team_task", "add_speedups", "summarise"]
