"""misc-bench: the measuring tool (algorithm quality, engine speed, physics speed).

Subcommands (``misc-bench SUB --help`` for the options):

- ``algorithm``: MISC over the built-in maps, K robots and both policies (complete, coverage,
  repetition, makespan, makespan / lower bound, fallback moves), the paper's plan beside the
  paper's figures, and the random-bounce baseline (``misc_world.bench.baseline``) as moves to reach 90%,
  99% and 100% coverage, with the bounce / MISC ratio from the same run;
- ``repeats``: where repeated moves come from, counted by the planner phase that made them and by the
  trip the robot was on (whether its goal ended OBSTACLE: found by a bump); ``--family N`` on the
  paper-like plans;
- ``paper-family``: MISC on a seeded family of paper-like plans (the triangle moved), with the plan's
  ground truth (walls found by bumping), with every blocked move felt, and the offline baseline
  (``misc_world.bench.family``): how much of the paper run's figure is the plan, how much is bumping;
- ``team``: K = 1..16 robots on the built-ins and seeded random office, cave, maze and warehouse
  maps: makespan, speed-up over K = 1, efficiency, repetition, idle and waiting ticks, beside the
  offline baseline that knows the map (``misc_world.bench.team``, ``misc_world.bench.offline``);
- ``engine``: planner moves per second on the in-process grid engine, and the wall time to cover
  a big open map (1000 x 1000, 16 robots by default; ``--profile`` prints the top functions);
- ``physics``: pymunk ticks per second for 3, 16, 64 robots and the share of a tick spent in the
  physics world versus the rest;
- ``distributed``: the distributed system (store, world, agent processes over Zenoh) against the
  in-process engine: wall-time ratio, lockstep tick latency against a raw Zenoh ping-pong, 1 to 16 agent
  processes on an open map and 64 on a bigger one (``misc_world.bench.distributed``);
- ``viewer [distributed]``: what logging to Rerun costs the in-process run, or with ``distributed`` the
  distributed run with every process logging (``misc_world.bench.viewer``);
- ``ros2``: what the ROS 2 view (misc-sim ``--ros2`` / ``--mcap``) costs a distributed run
  (``misc_world.bench.ros2``);
- ``micro``: the small timed figures tests used to assert (random maps, the ground truth of a
  1000 x 1000 map, decoding a small delta, a frozen robot's lease; ``misc_world.bench.micro``);
- ``all``: everything, quick.

Every output starts with the command line that reproduces it and the code version it measured;
every ratio is computed from figures of the same invocation.  Exit status 0 when the measurement
ran, 2 for bad options.
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import io
import json
import math
import pstats
import random
import shlex
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor

from rich.console import Console
from rich.table import Table

from misc_world.bench.common import (
    BenchError,
    Parser,
    auto_max_ticks,
    command_line,
    error_line,
    fmt_num,
    fmt_pct,
    header,
    int_list,
    make_console,
    map_list,
    median,
    policy_list,
    show_table,
    trim_pstats,
    write_json,
)

PAPER_FIGURES = {"cells": 1117, "steps": (493, 230, 456), "repetition": 0.0555}
DEFAULT_ROBOTS = "1,2,3,4,8"
DEFAULT_POLICIES = "rejoin,paper"
ENGINE_MAPS = "paper,gates,cave,open"
QUICK_BIG_SIZE = 200


# -- tasks (top level so that a process pool can run them) ---------------------------------------


def engines_task(map_name: str, k: int) -> dict:
    """One run of the same plan on the grid engine and on the pymunk world: both figures and whether
    the paths, bumps and statuses are the same."""
    from misc_world.engines.physics import PhysicsWorld
    from misc_world.floorplan import load
    from misc_world.floorplan.mapgen import random_geometric
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    out: dict = {"map": map_name, "k": k}
    try:
        plan = random_geometric(int(map_name.rsplit("-", 1)[1])) if map_name.startswith("random-geometric-") \
            else load(map_name)
        starts = resolve_starts(plan, k, {})
        mt = auto_max_ticks(int((~plan.blocked).sum()), plan.rows, plan.cols)
        for engine in ("grid", "physics"):
            cfg = RunConfig(plan=plan, starts=starts, map_name=map_name, engine=engine, max_ticks=mt)
            t0 = time.perf_counter()
            rep = run(cfg, engine=PhysicsWorld(plan) if engine == "physics" else None).report
            n = rep["coverable_cells"]
            out[engine] = {"complete": bool(rep["complete"]), "coverable": n,
                           "repetition": (rep["total_moves"] - n) / n if n else 0.0,
                           "makespan": rep["makespan_ticks"], "lower_bound": rep["lower_bound_moves"],
                           "bumps": sum(r["bumps"] for r in rep["robots"].values()),
                           "wall_s": time.perf_counter() - t0,
                           "trace": [(r["path"], r["status"], r["bumps"]) for _, r in sorted(rep["robots"].items())]}
        out["same"] = out["grid"].pop("trace") == out["physics"].pop("trace")
    except Exception as e:  # noqa: BLE001 - a broken run is a row of the table, not a crash
        out["error"] = f"{type(e).__name__}: {e}"
    return out


def _engines_table(console: Console, command: str, rows: list[dict]) -> None:
    t = Table(title="Geometric plans: the pymunk world beside the grid engine (repetition = (moves - N) / N)")
    for c in ("map", "cells", "K", "repetition grid", "repetition physics", "makespan grid",
              "makespan physics", "mk / lb", "bumps", "same paths", "physics s"):
        t.add_column(c, justify="left" if c == "map" else "right")
    for r in rows:
        if "error" in r:
            t.add_row(r["map"], "", str(r["k"]), f"[red]error: {r['error']}[/red]")
            continue
        g, p = r["grid"], r["physics"]
        mk = g["makespan"]
        t.add_row(r["map"], str(g["coverable"]), str(r["k"]), fmt_pct(g["repetition"]), fmt_pct(p["repetition"]),
                  fmt_num(mk), fmt_num(p["makespan"]),
                  f"{mk / g['lower_bound']:.2f}" if mk and g["lower_bound"] else "-", str(p["bumps"]),
                  "yes" if r["same"] else "[red]NO[/red]", f"{p['wall_s']:.1f}")
    show_table(console, t, command)


def misc_task(map_name: str, k: int, policy: str, max_ticks: int | None) -> dict:
    """One MISC run on a built-in map with the default starts; a small summary of its report."""
    from misc_world.floorplan import load
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    out: dict = {"map": map_name, "k": k, "policy": policy}
    try:
        plan = load(map_name)
        starts = resolve_starts(plan, k, {})
        mt = max_ticks or auto_max_ticks(int((~plan.blocked).sum()), plan.rows, plan.cols)
        t0 = time.perf_counter()
        rep = run(RunConfig(plan=plan, starts=starts, map_name=map_name, policy=policy, max_ticks=mt)).report
        wall = time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001 - a broken run is a row of the table, not a crash
        out["error"] = f"{type(e).__name__}: {e}"
        return out
    digest = hashlib.sha1(json.dumps({a: b for a, b in rep.items() if a != "wall_time_s"},
                                     sort_keys=True).encode()).hexdigest()[:12]
    robots = rep["robots"]
    n = rep["coverable_cells"]
    out.update({
        "coverable": n, "covered": rep["covered_cells"], "walled_off": rep["walled_off_cells"],
        "complete": bool(rep["complete"]),
        "coverage": (rep["covered_cells"] + rep["walled_off_cells"]) / n if n else 1.0,
        "total_moves": rep["total_moves"], "repetition": rep["repetition_rate"],
        "paper_repetition": rep.get("paper_repetition_rate"),
        "makespan": rep["makespan_ticks"], "lower_bound": rep["lower_bound_moves"], "ticks": rep["ticks"],
        "max_ticks": mt, "hit_max_ticks": rep["ticks"] >= mt,
        "fallback": sum(r.get("fallback_moves", 0) for r in robots.values()),
        "robot_moves": {rid: r["moves"] for rid, r in robots.items()},
        "statuses": sorted({r["status"] for r in robots.values()}),
        "wall_s": wall, "digest": digest,
    })
    return out


def bounce_task(map_name: str, k: int, seed: int, cap_factor: float, mode: str) -> dict:
    """One random-bounce run from the same starts MISC uses."""
    from misc_world.bench.baseline import bounce_run
    from misc_world.floorplan import load
    from misc_world.floorplan.starts import resolve_starts

    out: dict = {"map": map_name, "k": k, "seed": seed}
    try:
        plan = load(map_name)
        starts = resolve_starts(plan, k, {})
        t0 = time.perf_counter()
        r = bounce_run(plan, starts, seed=seed, cap_factor=cap_factor, mode=mode)
        wall = time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001
        out["error"] = f"{type(e).__name__}: {e}"
        return out
    out.update({"coverable": r.coverable, "cap": r.cap_moves, "ticks": r.ticks, "total_moves": r.total_moves,
                "moves_to": {str(t): m for t, m in r.moves_to.items()}, "tick_capped": r.tick_capped,
                "wall_s": wall})
    return out


def _call(spec: tuple) -> dict:
    fn, args = spec
    return fn(*args)


def run_tasks(specs: Sequence[tuple[Callable, tuple]], jobs: int, label: str = "") -> list[dict]:
    """Run task specs (function, args) in order, in ``jobs`` worker processes when jobs > 1."""
    show = sys.stderr.isatty()
    out: list[dict] = []
    if jobs <= 1:
        for i, spec in enumerate(specs):
            out.append(_call(spec))
            if show:
                print(f"\r{label} {i + 1}/{len(specs)}", end="", file=sys.stderr, flush=True)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            for i, r in enumerate(ex.map(_call, specs)):
                out.append(r)
                if show:
                    print(f"\r{label} {i + 1}/{len(specs)}", end="", file=sys.stderr, flush=True)
    if show and specs:
        print("\r" + " " * 40 + "\r", end="", file=sys.stderr, flush=True)
    return out


# -- algorithm -----------------------------------------------------------------------------------


def _algorithm_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="misc-bench algorithm", description="MISC quality over the built-in maps, the paper's "
                 "figures, and the random-bounce baseline.")
    ap.add_argument("--maps", default="all", help="comma-separated built-in maps (default all)")
    ap.add_argument("--robots", default=DEFAULT_ROBOTS, help=f"robot counts (default {DEFAULT_ROBOTS})")
    ap.add_argument("--policies", default=DEFAULT_POLICIES, help=f"policies (default {DEFAULT_POLICIES})")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1; the machine is shared)")
    ap.add_argument("--repeat", type=int, default=1, help="repeat each run (bounce: seeds seed..seed+N-1); "
                    "medians are printed (default 1)")
    ap.add_argument("--seed", type=int, default=0, help="first seed of the random-bounce robots (default 0)")
    ap.add_argument("--max-ticks", type=int, default=None, help="tick bound of a MISC run "
                    "(default 10 x cells + 4 x (rows + cols) + 500)")
    ap.add_argument("--bounce-cap", type=float, default=200.0, help="random-bounce move cap, x the cells "
                    "(default 200)")
    ap.add_argument("--bounce-mode", default="angle", choices=("angle", "axis"),
                    help="random-bounce turn model (misc_world.bench.baseline; default angle)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the random-bounce baseline")
    ap.add_argument("--geometric", type=int, default=None, metavar="N",
                    help="geometric plans run on both engines (the paper plan and N-1 seeded random ones; "
                    "default 6 with --maps all, else 0)")
    ap.add_argument("--json", metavar="FILE", help="also write every figure as JSON")
    return ap


def _agg_misc(runs: list[dict]) -> dict:
    """The median of repeated runs of one configuration (they should be identical)."""
    ok = [r for r in runs if "error" not in r]
    if not ok:
        return runs[0]
    a = dict(ok[0])
    for key in ("wall_s",):
        a[key] = median([r[key] for r in ok])
    for key in ("coverage", "total_moves", "repetition", "ticks", "fallback"):
        a[key] = median([r[key] for r in ok])
    mks = [r["makespan"] if r["makespan"] is not None else math.inf for r in ok]
    m = median(mks)
    a["makespan"] = None if math.isinf(m) else m
    a["complete"] = all(r["complete"] for r in ok)
    a["deterministic"] = len({r["digest"] for r in ok}) == 1
    a["runs"] = len(ok)
    return a


def _agg_bounce(runs: list[dict], thresholds: Sequence[str]) -> dict:
    ok = [r for r in runs if "error" not in r]
    if not ok:
        return runs[0]
    a = {"map": ok[0]["map"], "k": ok[0]["k"], "coverable": ok[0]["coverable"], "cap": ok[0]["cap"],
         "seeds": [r["seed"] for r in ok], "moves_to": {}, "reached": {},
         "wall_s": median([r["wall_s"] for r in ok]), "tick_capped": sum(r["tick_capped"] for r in ok)}
    for t in thresholds:
        vals = [r["moves_to"][t] if r["moves_to"][t] is not None else math.inf for r in ok]
        a["moves_to"][t] = median(vals)
        a["reached"][t] = sum(not math.isinf(v) for v in vals)
    a["runs"] = len(ok)
    return a


def cmd_algorithm(rest: Sequence[str], console: Console) -> int:
    args = _algorithm_parser().parse_args(list(rest))
    maps = map_list(args.maps)
    ks = int_list(args.robots, "--robots")
    policies = policy_list(args.policies)
    if args.jobs < 1 or args.repeat < 1:
        raise BenchError("--jobs and --repeat must be at least 1")
    if args.bounce_cap <= 0:
        raise BenchError("--bounce-cap must be positive")
    command = command_line("algorithm", rest)
    prov = header(console, command)
    t_start = time.perf_counter()

    configs = [(m, k, p) for m in maps for k in ks for p in policies]
    shown = list(configs)
    if "paper" in maps and 3 not in ks:  # the paper's own setting, for the comparison below
        configs += [("paper", 3, p) for p in policies]
    specs = [(misc_task, (m, k, p, args.max_ticks)) for (m, k, p) in configs for _ in range(args.repeat)]
    raw = run_tasks(specs, args.jobs, "misc")
    misc: dict[tuple, dict] = {}
    for i, cfg in enumerate(configs):
        misc[cfg] = _agg_misc(raw[i * args.repeat:(i + 1) * args.repeat])

    rep_note = f", median of {args.repeat} runs" if args.repeat > 1 else ""
    t = Table(title=f"MISC on the in-process grid engine{rep_note}")
    cols = ["map", "cells", "K", "policy", "complete", "coverage", "repetition", "makespan", "lower bd",
            "mk / lb", "fallback", "wall s"]
    if args.repeat > 1:
        cols.append("same")
    for c in cols:
        t.add_column(c, justify="left" if c in ("map", "policy", "complete") else "right")
    for cfg in shown:
        r = misc[cfg]
        if "error" in r:
            t.add_row(cfg[0], "", str(cfg[1]), cfg[2], f"[red]error: {r['error']}[/red]")
            continue
        done = "yes" if r["complete"] else "[red]NO[/red]" + (" (max ticks)" if r["hit_max_ticks"] else "")
        mk = r["makespan"]
        row = [cfg[0], str(r["coverable"]), str(cfg[1]), cfg[2], done, fmt_pct(r["coverage"], 1),
               fmt_pct(r["repetition"]), fmt_num(mk), str(r["lower_bound"]),
               f"{mk / r['lower_bound']:.2f}" if mk and r["lower_bound"] else "-",
               fmt_num(r["fallback"]), f"{r['wall_s']:.2f}"]
        if args.repeat > 1:
            row.append("yes" if r["deterministic"] else "[red]NO[/red]")
        t.add_row(*row)
    show_table(console, t, command)
    for p in policies:
        rs = [misc[c] for c in shown if c[2] == p and "error" not in misc[c]]
        if rs:
            ratios = [r["makespan"] / r["lower_bound"] for r in rs if r["makespan"] and r["lower_bound"]]
            console.print(
                f"policy {p}: {sum(r['complete'] for r in rs)}/{len(rs)} complete, mean repetition "
                f"{fmt_pct(statistics.fmean(r['repetition'] for r in rs))}, median repetition "
                f"{fmt_pct(median([r['repetition'] for r in rs]))}, mean makespan / lower bound "
                + (f"{statistics.fmean(ratios):.2f}" if ratios else "-")
                + f", fallback moves {sum(int(r['fallback']) for r in rs):,}")

    if "paper" in maps:
        _paper_table(console, command, [(p, misc[("paper", 3, p)]) for p in policies])

    engines: list[dict] = []
    n_geo = args.geometric if args.geometric is not None else (6 if args.maps == "all" else 0)
    if n_geo > 0:
        gmaps = ["paper"] + [f"random-geometric-{i}" for i in range(n_geo - 1)]
        engines = run_tasks([(engines_task, (m, k)) for m in gmaps for k in ks], args.jobs, "engines")
        _engines_table(console, command, engines)

    bounce: dict[tuple, dict] = {}
    thresholds = ("0.9", "0.99", "1.0")
    if not args.no_baseline:
        bconfigs = [(m, k) for m in maps for k in ks]
        bspecs = [(bounce_task, (m, k, args.seed + s, args.bounce_cap, args.bounce_mode))
                  for (m, k) in bconfigs for s in range(args.repeat)]
        braw = run_tasks(bspecs, args.jobs, "bounce")
        for i, cfg in enumerate(bconfigs):
            bounce[cfg] = _agg_bounce(braw[i * args.repeat:(i + 1) * args.repeat], thresholds)
        _bounce_table(console, command, bconfigs, bounce, misc, policies[0], thresholds, args)

    wall = time.perf_counter() - t_start
    console.print(f"total wall time {wall:.1f} s", style="dim")
    write_json(args.json, {"command": command, "provenance": prov, "wall_s": wall,
                            "misc": [misc[c] for c in configs],
                            "bounce": [bounce[c] for c in bounce], "engines": engines,
                            "paper_figures": PAPER_FIGURES})
    return 0


def _paper_table(console: Console, command: str, runs: list[tuple[str, dict]]) -> None:
    pf = PAPER_FIGURES
    t = Table(title="The paper's plan, 3 robots (corner starts), against the paper", min_width=72)
    t.add_column("figure", justify="left")
    t.add_column("paper", justify="right")
    for p, _ in runs:
        t.add_column(f"MISC {p}", justify="right")
    ok = [(p, r) for p, r in runs]

    def cells(fn: Callable[[dict], str]) -> list[str]:
        return [fn(r) if "error" not in r else "error" for _, r in ok]

    t.add_row("cells", str(pf["cells"]), *cells(lambda r: str(r["coverable"])))
    for i, steps in enumerate(pf["steps"]):
        rid = str(i + 1)
        t.add_row(f"robot {rid} steps", str(steps), *cells(lambda r, rid=rid: str(r["robot_moves"].get(rid, "-"))))
    t.add_row("total steps", str(sum(pf["steps"])), *cells(lambda r: str(int(r["total_moves"]))))
    t.add_row("repetition (moves - N) / N", fmt_pct(pf["repetition"]),
              *cells(lambda r: fmt_pct(r["paper_repetition"])))
    t.add_row("repeated moves / moves", "-", *cells(lambda r: fmt_pct(r["repetition"])))
    t.add_row("complete", "yes", *cells(lambda r: "yes" if r["complete"] else "NO"))
    t.add_row("makespan", f"{max(pf['steps'])} steps",
              *cells(lambda r: f"{fmt_num(r['makespan'])} ticks"))
    t.add_row("max robot steps / paper's", "1.00",
              *cells(lambda r: f"{max(r['robot_moves'].values()) / max(pf['steps']):.2f}"))
    show_table(console, t, command, "steps = forward moves; makespan in ticks, turns included")


def _bounce_table(console: Console, command: str, bconfigs: list[tuple], bounce: dict, misc: dict,
                  policy: str, thresholds: Sequence[str], args) -> None:
    rep_note = f", median of seeds {args.seed}..{args.seed + args.repeat - 1}" if args.repeat > 1 else \
        f", seed {args.seed}"
    t = Table(title=f"Random-bounce baseline ({args.bounce_mode} mode{rep_note}): summed moves to reach coverage "
              f"(cap {args.bounce_cap:g} x cells), against MISC {policy}")
    for c in ("map", "cells", "K", "to 90%", "to 99%", "to 100%", "100% / cells", f"MISC {policy} moves",
              "bounce / MISC", "wall s"):
        t.add_column(c, justify="left" if c == "map" else "right")
    ratios = []
    for cfg in bconfigs:
        b = bounce[cfg]
        if "error" in b:
            t.add_row(cfg[0], "", str(cfg[1]), f"[red]error: {b['error']}[/red]")
            continue
        vals = []
        for th in thresholds:
            v = b["moves_to"][th]
            s = fmt_num(v)
            if b["runs"] > 1 and 0 < b["reached"][th] < b["runs"]:
                s += f" ({b['reached'][th]}/{b['runs']})"
            vals.append(s)
        full = b["moves_to"]["1.0"]
        m = misc.get((cfg[0], cfg[1], policy))
        mm = m["total_moves"] if m and "error" not in m and m["complete"] else None
        ratio = full / mm if mm and not math.isinf(full) else None
        if ratio is not None:
            ratios.append(ratio)
        t.add_row(cfg[0], str(b["coverable"]), str(cfg[1]), *vals,
                  "-" if math.isinf(full) else f"{full / b['coverable']:.1f}",
                  fmt_num(mm), "-" if ratio is None else f"{ratio:.1f}x", f"{b['wall_s']:.2f}")
    show_table(console, t, command, "moves summed over robots; the same starts as MISC; '>cap': not reached "
          "within the cap")
    if ratios:
        console.print(f"bounce moves to 100% / MISC {policy} moves: median {median(ratios):.1f}x, "
                      f"range {min(ratios):.1f}x to {max(ratios):.1f}x over {len(ratios)} configurations "
                      "where both completed")


# -- engine --------------------------------------------------------------------------------------


class _Timeout(Exception):
    pass


def _engine_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="misc-bench engine", description="Planner moves per second on the in-process grid "
                 "engine, and the wall time to cover a big open map.")
    ap.add_argument("--maps", default=ENGINE_MAPS, help=f"maps for the moves/s table (default {ENGINE_MAPS})")
    ap.add_argument("--robots", default="3", help="robot counts for the moves/s table (default 3)")
    ap.add_argument("--repeat", type=int, default=1, help="repeat each small run; medians are printed (default 1)")
    ap.add_argument("--big-size", type=int, default=1000, help="side of the big open map (0: skip; default 1000)")
    ap.add_argument("--big-robots", type=int, default=16, help="robots on the big map (default 16)")
    ap.add_argument("--big-timeout", type=float, default=900.0, help="give up the big run after this many "
                    "seconds (default 900)")
    ap.add_argument("--office-size", type=int, default=1000, help="side of the office-like map (mapgen.office_map; "
                    "0: skip; default 1000)")
    ap.add_argument("--office-robots", type=int, default=256, help="robots on the office map (default 256)")
    ap.add_argument("--office-timeout", type=float, default=1800.0, help="give up the office run after this many "
                    "seconds (default 1800)")
    ap.add_argument("--profile", action="store_true", help="run the big run under cProfile and print the top "
                    "functions by cumulative time")
    ap.add_argument("--profile-top", type=int, default=15, help="functions to print with --profile (default 15)")
    ap.add_argument("--profile-sort", default="cumulative", choices=("cumulative", "tottime", "ncalls"),
                    help="order of the printed functions (default cumulative)")
    ap.add_argument("--profile-out", metavar="FILE", help="with --profile, also dump the pstats file")
    ap.add_argument("--json", metavar="FILE", help="also write every figure as JSON")
    return ap


def _small_engine_run(map_name: str, k: int) -> dict:
    from misc_world.floorplan import load
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    plan = load(map_name)
    starts = resolve_starts(plan, k, {})
    mt = auto_max_ticks(int((~plan.blocked).sum()), plan.rows, plan.cols)
    robot_ticks = [0]
    last_tick = [0]

    def on_tick(tick, core, grid, planners) -> None:
        # (after one tick, or after a run of ticks advanced at once: no robot joined or ended in it)
        robot_ticks[0] += len(core.live()) * (tick - last_tick[0])
        last_tick[0] = tick

    on_tick.skips_ticks = True

    t0 = time.perf_counter()
    rep = run(RunConfig(plan=plan, starts=starts, map_name=map_name, max_ticks=mt), on_tick=on_tick).report
    wall = time.perf_counter() - t0
    return {"map": map_name, "k": k, "cells": rep["coverable_cells"], "ticks": rep["ticks"],
            "moves": rep["total_moves"], "robot_ticks": robot_ticks[0], "wall_s": wall,
            "complete": rep["complete"]}


def big_run(size: int, robots: int, timeout_s: float, profile: bool = False,
            progress: Callable[[str], None] | None = None, kind: str = "open") -> tuple[dict, pstats.Stats | None]:
    """Cover an open ``size`` x ``size`` map (``kind="office"``: ``mapgen.office_map``, seed 0, with the
    default tick limit of ``metrics.default_max_ticks``) with ``robots`` robots on the in-process grid engine.

    Bounded by a tick limit (4 x cells / robots + 20 x size + 1000) and by ``timeout_s`` of wall
    time (checked from the engine's ``on_tick`` hook, after every tick or run of ticks advanced at once).  Records the wall time at which
    coverage reached 99% and 100%, when the last tick ended (the robots' tail after coverage
    included) and when ``run`` returned (its report built).  Returns the figures, and the profile
    when ``profile``.
    """
    from misc_world.floorplan.mapgen import office_map, open_map
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    t0 = time.perf_counter()
    plan = open_map(size, size) if kind == "open" else office_map(size, size, 0)
    starts = resolve_starts(plan, robots, {})
    setup = time.perf_counter() - t0
    cells = int((~plan.blocked).sum())
    max_ticks = 4 * cells // max(1, robots) + 20 * size + 1000 if kind == "open" else None
    cpu0 = time.process_time()
    last: dict = {"tick": 0, "moves": 0, "covered": 0, "t_last_tick": None, "t99": None, "t100": None,
                  "tick99": None, "moves100": None}
    state = {"next_progress": 10.0}
    t_run = time.perf_counter()

    def on_tick(tick, core, grid, planners) -> None:
        now = time.perf_counter()
        el = now - t_run
        rec = core.recorder
        last["t_last_tick"] = el
        if last["t99"] is None and rec.covered_count >= 0.99 * rec.coverable_count:
            last["t99"], last["tick99"] = el, tick
        if last["t100"] is None and rec.makespan is not None:
            last["t100"], last["moves100"] = el, rec.total_moves
        if el >= state["next_progress"] or el > timeout_s:
            last.update(tick=tick, moves=rec.total_moves, covered=rec.covered_count)
            if progress is not None:
                progress(f"  big run: tick {tick:,}, {rec.covered_count:,}/{rec.coverable_count:,} cells covered, "
                         f"{rec.total_moves:,} moves, {el:.0f} s")
            state["next_progress"] = el + 10.0
            if el > timeout_s:
                raise _Timeout

    # ``run`` may advance up to ``inprocess.FF_MAX`` ticks between two calls: 99% is seen at most that
    # many ticks late (100% never: no run of ticks advanced at once ends coverage)
    on_tick.skips_ticks = True

    prof = cProfile.Profile() if profile else None
    out: dict = {"size": size, "robots": robots, "cells": cells, "setup_s": setup, "max_ticks": max_ticks,
                 "profiled": profile, "timeout_s": timeout_s, "kind": kind}
    try:
        if prof is not None:
            prof.enable()
        try:
            res = run(RunConfig(plan=plan, starts=starts, map_name=plan.name, max_ticks=max_ticks),
                      on_tick=on_tick)
        finally:
            if prof is not None:
                prof.disable()
        wall = time.perf_counter() - t_run
        rep = res.report
        out.update({"timed_out": False, "wall_s": wall, "complete": rep["complete"], "ticks": rep["ticks"],
                    "makespan": rep["makespan_ticks"], "lower_bound": rep["lower_bound_moves"],
                    "moves": rep["total_moves"], "covered": rep["covered_cells"],
                    "coverable": rep["coverable_cells"], "repetition": rep["repetition_rate"],
                    "fallback": sum(r.get("fallback_moves", 0) for r in rep["robots"].values())})
    except _Timeout:
        wall = time.perf_counter() - t_run
        out.update({"timed_out": True, "wall_s": wall, "complete": last["t100"] is not None, "ticks": last["tick"],
                    "moves": last["moves"], "covered": last["covered"], "coverable": cells})
    out.update({"to99_s": last["t99"], "to100_s": last["t100"], "last_tick_s": last["t_last_tick"],
                "tick99": last["tick99"], "moves100": last["moves100"], "cpu_s": time.process_time() - cpu0})
    # the cover rate: moves up to full coverage over the time it took (the tail after it apart)
    if last["t100"]:
        out["moves_per_s"] = last["moves100"] / last["t100"]
        out["ticks_per_s"] = (out.get("makespan") or last["tick"]) / last["t100"]
    else:
        out["moves_per_s"] = out["moves"] / out["wall_s"] if out["wall_s"] > 0 else float("inf")
        out["ticks_per_s"] = out["ticks"] / out["wall_s"] if out["wall_s"] > 0 else float("inf")
    stats = pstats.Stats(prof) if prof is not None else None
    return out, stats


def cmd_engine(rest: Sequence[str], console: Console) -> int:
    args = _engine_parser().parse_args(list(rest))
    maps = map_list(args.maps)
    ks = int_list(args.robots, "--robots")
    if args.repeat < 1 or args.big_size < 0 or args.big_robots < 1 or args.big_timeout <= 0:
        raise BenchError("--repeat and --big-robots must be at least 1, --big-size at least 0, "
                         "--big-timeout positive")
    if 0 < args.big_size < 4:
        raise BenchError("--big-size must be 0 (skip) or at least 4")
    command = command_line("engine", rest)
    prov = header(console, command)

    rows = []
    t = Table(title="Planner speed on the in-process grid engine (whole runs: planner + engine + recorder)"
              + (f", median of {args.repeat}" if args.repeat > 1 else ""))
    for c in ("map", "cells", "K", "complete", "ticks", "moves", "robot-ticks", "wall s", "moves/s", "ticks/s",
              "robot-ticks/s"):
        t.add_column(c, justify="left" if c in ("map", "complete") else "right")
    for m in maps:
        for k in ks:
            runs = [_small_engine_run(m, k) for _ in range(args.repeat)]
            r = dict(runs[0])
            r["wall_s"] = median([x["wall_s"] for x in runs])
            rows.append(r)
            w = r["wall_s"] or float("inf")
            t.add_row(m, str(r["cells"]), str(k), "yes" if r["complete"] else "NO", f"{r['ticks']:,}",
                      f"{r['moves']:,}", f"{r['robot_ticks']:,}", f"{r['wall_s']:.3f}", f"{r['moves'] / w:,.0f}",
                      f"{r['ticks'] / w:,.0f}", f"{r['robot_ticks'] / w:,.0f}")
    if rows:
        show_table(console, t, command)
        tot_m = sum(r["moves"] for r in rows)
        tot_w = sum(r["wall_s"] for r in rows)
        console.print(f"all small runs: {tot_m:,} moves in {tot_w:.2f} s = {tot_m / tot_w:,.0f} moves/s")

    big = None
    if args.big_size:
        console.print(f"big run: open {args.big_size} x {args.big_size} map, {args.big_robots} robots"
                      + (" under cProfile (times inflated)" if args.profile else "") + " ...")

        def progress(msg: str) -> None:
            print(msg, file=sys.stderr, flush=True)

        big, stats = big_run(args.big_size, args.big_robots, args.big_timeout, args.profile, progress)
        bt = Table(title=f"Covering an open {args.big_size} x {args.big_size} map with {args.big_robots} robots "
                   "(in-process grid engine" + (", under cProfile" if args.profile else "") + ")")
        for c in ("cells", "robots", "complete", "makespan", "mk / lb", "moves", "repet.", "to 99% s",
                  "to 100% s", "moves/s", "ticks/s", "run end s", "report s", "< 60 s"):
            bt.add_column(c, justify="right")
        done = "yes" if big["complete"] else "[red]NO[/red]"
        if big["timed_out"]:
            done += " [red](timed out)[/red]"
        mk, lb = big.get("makespan"), big.get("lower_bound")
        t100, tend = big["to100_s"], big["last_tick_s"]
        bt.add_row(f"{big['cells']:,}", str(big["robots"]), done, fmt_num(mk),
                   f"{mk / lb:.2f}" if mk and lb else "-", f"{big['moves']:,}",
                   fmt_pct(big.get("repetition")), fmt_num(big["to99_s"], 1), fmt_num(t100, 1),
                   f"{big['moves_per_s']:,.0f}", f"{big['ticks_per_s']:,.1f}", f"{big['wall_s']:.1f}",
                   "-" if tend is None or big["timed_out"] else f"{big['wall_s'] - tend:.1f}",
                   ("yes" if t100 is not None and t100 < 60 else "no") + (" (profiled)" if args.profile else ""))
        show_table(console, bt, command, "moves/s and ticks/s up to full coverage; 'run end': until every robot "
              f"ended and the report was built; 'report s': after the last tick; '< 60 s': to 100%; map and "
              f"starts set up in {big['setup_s']:.2f} s")
        if stats is not None:
            buf = io.StringIO()
            stats.stream = buf
            stats.sort_stats(args.profile_sort).print_stats(args.profile_top)
            console.print(f"top {args.profile_top} functions by {args.profile_sort} (cProfile, {command}):")
            console.print(trim_pstats(buf.getvalue()), markup=False, highlight=False)
            if args.profile_out:
                stats.dump_stats(args.profile_out)
                console.print(f"profile written to {args.profile_out} (python -m pstats {args.profile_out})")
    office = None
    if args.office_size:
        console.print(f"office run: {args.office_size} x {args.office_size} office-like map, {args.office_robots} "
                      "robots ...")
        office, _ = big_run(args.office_size, args.office_robots, args.office_timeout, False,
                            lambda msg: print(msg.replace("big run", "office run"), file=sys.stderr, flush=True),
                            kind="office")
        ot = Table(title=f"Covering an office-like {args.office_size} x {args.office_size} map (rooms of 15-30 cells, "
                   f"1-3 cell doors) with {args.office_robots} robots (in-process grid engine)")
        for c in ("free cells", "robots", "complete", "makespan", "mk / lb", "moves", "repet.", "to 99% s",
                  "to 100% s", "run end s", "CPU s"):
            ot.add_column(c, justify="right")
        mk, lb = office.get("makespan"), office.get("lower_bound")
        done = ("yes" if office["complete"] else "[red]NO[/red]") + (" [red](timed out)[/red]"
                                                                    if office["timed_out"] else "")
        ot.add_row(f"{office['cells']:,}", str(office["robots"]), done, fmt_num(mk),
                   f"{mk / lb:.2f}" if mk and lb else "-", f"{office['moves']:,}", fmt_pct(office.get("repetition")),
                   fmt_num(office["to99_s"], 1), fmt_num(office["to100_s"], 1), f"{office['wall_s']:.1f}",
                   f"{office['cpu_s']:.1f}")
        show_table(console, ot, command, "mapgen.office_map(size, size, seed 0); tick limit: the default for the "
                   "map and robots (metrics.default_max_ticks)")
    payload = {"command": command, "provenance": prov, "small": rows, "big": big, "office": office}
    payload["figures"] = engine_figures(payload)
    write_json(args.json, payload)
    return 0


ENGINE_FIGURES_SCHEMA = "misc-bench-engine-figures/1"


def engine_figures(payload: dict) -> dict:
    """Every figure ``misc-bench engine`` prints, under stable flat names (``figures`` in the JSON):
    ``small.<map>.k<K>.*`` (cells, ticks, moves, robot_ticks, wall_s, moves_per_s, ticks_per_s,
    robot_ticks_per_s, complete), ``small.moves_per_s``, and ``big.*`` / ``office.*`` for the big runs
    (cells, robots, complete, makespan, makespan_over_lb, moves, repetition, to99_s, to100_s, moves_per_s,
    ticks_per_s, run_end_s, report_s, setup_s, timed_out)."""
    out: dict = {"schema": ENGINE_FIGURES_SCHEMA}
    rows = payload.get("small") or []
    for r in rows:
        pre = f"small.{r['map']}.k{r['k']}"
        w = r["wall_s"] or float("inf")
        for k in ("cells", "ticks", "moves", "robot_ticks", "wall_s", "complete"):
            out[f"{pre}.{k}"] = r[k]
        out[f"{pre}.moves_per_s"] = r["moves"] / w
        out[f"{pre}.ticks_per_s"] = r["ticks"] / w
        out[f"{pre}.robot_ticks_per_s"] = r["robot_ticks"] / w
    if rows:
        out["small.moves_per_s"] = sum(r["moves"] for r in rows) / (sum(r["wall_s"] for r in rows) or float("inf"))
    for name in ("big", "office"):
        big = payload.get(name)
        if not big:
            continue
        mk, lb = big.get("makespan"), big.get("lower_bound")
        fig = {"cells": big.get("cells"), "coverable": big.get("coverable"), "robots": big.get("robots"),
               "complete": big.get("complete"), "timed_out": big.get("timed_out"), "makespan": mk,
               "makespan_over_lb": mk / lb if mk and lb else None, "moves": big.get("moves"),
               "repetition": big.get("repetition"), "to99_s": big.get("to99_s"), "to100_s": big.get("to100_s"),
               "moves_per_s": big.get("moves_per_s"), "ticks_per_s": big.get("ticks_per_s"),
               "run_end_s": big.get("wall_s"), "setup_s": big.get("setup_s"), "cpu_s": big.get("cpu_s"),
               "report_s": (big["wall_s"] - big["last_tick_s"]) if big.get("last_tick_s") is not None
               and not big.get("timed_out") else None}
        for k, v in fig.items():
            if v is not None:
                out[f"{name}.{k}"] = v
    return out


# -- physics -------------------------------------------------------------------------------------


def _physics_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="misc-bench physics", description="pymunk physics ticks per second (paper plan) and "
                 "the share of a tick spent in the physics world.")
    ap.add_argument("--robots", default="3,16,64", help="robot counts (default 3,16,64)")
    ap.add_argument("--ticks", type=int, default=200, help="ticks per measurement (default 200)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random-bounce robots and their "
                    "starts (default 0)")
    ap.add_argument("--json", metavar="FILE", help="also write every figure as JSON")
    return ap


def physics_split(robots: int, ticks: int, plan=None, seed: int = 0) -> dict:
    """Where a physics tick goes: random-bounce robots (``baseline.BounceController``) on the
    pymunk world, timing the controller, ``PhysicsWorld.step`` and, inside it, pymunk's
    ``Space.step`` (solver and the servo callbacks)."""
    from misc_world.bench.baseline import BounceController
    from misc_world.bench.physics import bench_world

    rng = random.Random(seed)
    plan, world, states = bench_world(robots, plan, rng)
    solver = [0.0]
    space_step = world.space.step

    def timed_step(dt: float) -> None:
        s = time.perf_counter()
        space_step(dt)
        solver[0] += time.perf_counter() - s

    world.space.step = timed_step  # this world's own space only
    ctl = BounceController(rng)
    t_ctl = t_world = 0.0
    t0 = time.perf_counter()
    for _ in range(ticks):
        a = time.perf_counter()
        actions = ctl.decide(states)
        b = time.perf_counter()
        states = world.step(actions)
        c = time.perf_counter()
        t_ctl += b - a
        t_world += c - b
    wall = time.perf_counter() - t0
    return {"robots": robots, "ticks": ticks, "wall_s": wall, "ticks_per_s": ticks / wall if wall else math.inf,
            "world_share": t_world / wall if wall else 0.0, "solver_share": solver[0] / wall if wall else 0.0,
            "rest_share": 1 - t_world / wall if wall else 0.0,
            "steps_per_tick": world.stats.physics_steps / max(1, ticks)}


def cmd_physics(rest: Sequence[str], console: Console) -> int:
    args = _physics_parser().parse_args(list(rest))
    ks = int_list(args.robots, "--robots")
    if args.ticks < 1:
        raise BenchError("--ticks must be at least 1")
    command = command_line("physics", rest)
    prov = header(console, command)
    from misc_world.bench.physics import bench_physics, bench_plan

    plan = bench_plan()
    t = Table(title=f"pymunk physics on {plan.name} ({plan.rows} x {plan.cols}), {args.ticks} ticks")
    for c in ("robots", "ticks/s", "ticks/cpu-s", "steps/tick", "moves/robot/tick", "wall s",
              "split ticks/s", "physics world", "of which Space.step", "rest"):
        t.add_column(c, justify="right")
    rows = []
    for k in ks:
        r = bench_physics(k, args.ticks, plan, seed=args.seed)
        s = physics_split(k, args.ticks, plan, seed=args.seed)
        rows.append({"bench_physics": r, "split": s})
        t.add_row(str(k), f"{r['ticks_per_s']:,.0f}", f"{r['ticks_per_cpu_s']:,.0f}", f"{r['steps_per_tick']:.1f}",
                  f"{r['moves_per_robot_tick']:.2f}", f"{r['wall_s']:.2f}", f"{s['ticks_per_s']:,.0f}",
                  fmt_pct(s["world_share"], 1), fmt_pct(s["solver_share"], 1), fmt_pct(s["rest_share"], 1))
    show_table(console, t, command, "ticks/s: misc_world.bench.physics.bench_physics (its random walkers); the split: "
          "a second run with random-bounce robots timing PhysicsWorld.step and pymunk's Space.step inside it; "
          "'rest' is the controller and the loop (in process: messaging is measured by misc-bench distributed)")
    write_json(args.json, {"command": command, "provenance": prov, "rows": rows})
    return 0


# -- delegated -----------------------------------------------------------------------------------


def cmd_delegated(sub: str, rest: Sequence[str], console: Console) -> int:
    """``misc-bench distributed`` and ``misc-bench viewer`` live in misc_world.bench.distributed
    (imported only when asked for: they start processes and Zenoh)."""
    from misc_world.bench.distributed import main as distributed_main

    return int(distributed_main([sub, *rest]) or 0)


# -- all -----------------------------------------------------------------------------------------


def _all_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="misc-bench all", description="Every benchmark, quick.")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes for the algorithm table (default 1)")
    ap.add_argument("--big-size", type=int, default=QUICK_BIG_SIZE,
                    help=f"side of the big open map (default {QUICK_BIG_SIZE}; 1000 for the real figure)")
    ap.add_argument("--big-robots", type=int, default=16, help="robots on the big open map (default 16)")
    ap.add_argument("--physics-ticks", type=int, default=100,
                    help="ticks per measurement of misc-bench physics (default 100)")
    return ap


def cmd_all(rest: Sequence[str], console: Console) -> int:
    args = _all_parser().parse_args(list(rest))
    console.print(f"[bold]$ {command_line('all', rest)}[/bold]")
    plan = [
        ("algorithm", ["--jobs", str(args.jobs)]),
        ("engine", ["--big-size", str(args.big_size), "--big-robots", str(args.big_robots), "--office-size", "100",
                    "--office-robots", "16"]),
        ("physics", ["--ticks", str(args.physics_ticks)]),
        ("micro", []),
        ("distributed", []),
        ("viewer", []),
    ]
    worst = 0
    for sub, sub_args in plan:
        console.rule(f"misc-bench {shlex.join([sub, *sub_args])}")
        rc = _dispatch(sub, sub_args, console)
        worst = max(worst, rc)
    return worst


# -- main ----------------------------------------------------------------------------------------

COMMANDS = ("algorithm", "repeats", "paper-family", "team", "engine", "physics", "distributed", "viewer", "ros2", "micro",
            "all")


def repeat_causes(plan, k: int, max_ticks: int = 20000, options: dict | None = None,
                  trips: dict[tuple[str, bool], int] | None = None) -> tuple[dict[str, int], int, int]:
    """Where a run's repeated moves come from: every move into a cell some robot had covered already,
    counted by the phase of the planner that made it (its phase when it decided the move).  Returns
    (counts by phase, total moves, coverable cells).  ``trips``, when given, also counts them by the
    trip the robot was on (``Planner.route_kind``, "-" for none) and whether that trip's goal ended
    OBSTACLE in the run's map (a cell planned beyond a wall that a bump found later); ``options``:
    planner keyword options."""
    from misc_mapstore.protocol.lattice import OBSTACLE
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    cfg = RunConfig(plan=plan, starts=resolve_starts(plan, k, {}), max_ticks=max_ticks,
                    planner_options=dict(options or {}))
    covered = set(cfg.starts.values())
    where = dict(cfg.starts)
    phase: dict[str, str] = {}
    trip: dict[str, tuple[str, tuple | None]] = {}
    counts: dict[str, int] = {}
    on_trip: list[tuple[str, tuple | None]] = []

    def hook(tick, core, grid, planners):
        for rid, c in core.engine.occupied().items():
            if rid in where and where[rid] != c and c in covered:
                counts[phase.get(rid, "?")] = counts.get(phase.get(rid, "?"), 0) + 1
                on_trip.append(trip.get(rid, ("-", None)))
            covered.add(c)
            where[rid] = c
        for rid, p in planners.items():
            phase[rid] = p.phase
            trip[rid] = (p.route_kind, p.route_goal) if p.route else ("-", None)

    res = run(cfg, on_tick=hook)
    if trips is not None:
        for kind, goal in on_trip:
            key = (kind, goal is not None and int(res.grid.array[goal]) == OBSTACLE)
            trips[key] = trips.get(key, 0) + 1
    rep = res.report
    return counts, rep["total_moves"], rep["coverable_cells"]


def cmd_repeats(rest: Sequence[str], console: Console) -> int:
    from misc_mapstore.cli_args import count, positive_int

    # Parser: a bad option is one line, status 2 (before: argparse's usage and error, and --robots 0 measured
    # no robot at all, status 0)
    ap = Parser(prog="misc-bench repeats",
                description="Where repeated moves come from, by planner phase and by trip "
                "(the built-ins and seeded random maps, or the paper-like family).")
    ap.add_argument("--robots", type=positive_int, default=3, metavar="K", help="robots of every run (default 3)")
    ap.add_argument("--random", type=count, default=60, metavar="N",
                    help="how many seeded random maps beside the built-ins (default 60)")
    ap.add_argument("--family", type=count, default=0, metavar="N",
                    help="instead: the first N paper-like plans of misc-bench paper-family (walls found by bumping)")
    ap.add_argument("--felt", action="store_true", help="with --family: every blocked move felt at rest")
    ap.add_argument("--options", metavar="KEY=VALUE,...", default="",
                    help="planner keyword options (as misc-bench team --variant)")
    args = ap.parse_args(list(rest))
    if args.felt and not args.family:
        raise BenchError("misc-bench repeats: --felt needs --family N")
    command = command_line("repeats", rest)
    header(console, command)
    from misc_world.bench.team import _check_options, parse_variant
    from misc_world.floorplan import builtin_names, load
    from misc_world.floorplan.mapgen import random_map

    _, options = parse_variant("misc:" + args.options)
    _check_options(options)
    if args.family:
        from misc_world.bench.family import felt_everywhere, variant_plans

        plans = [felt_everywhere(p) if args.felt else p for p in variant_plans(args.family)]
        what = f"{len(plans)} paper-like plans" + (", every blocked move felt" if args.felt else "")
    else:
        plans = [load(n) for n in builtin_names()] + [random_map(s) for s in range(args.random)]
        what = f"{len(plans)} maps"
    total: dict[str, int] = {}
    by_trip: dict[tuple[str, bool], int] = {}
    moves = cells = 0
    for plan in plans:
        c, m, n = repeat_causes(plan, args.robots, options=options, trips=by_trip)
        for key, v in c.items():
            total[key] = total.get(key, 0) + v
        moves, cells = moves + m, cells + n
    rep = sum(total.values())
    summary = (f"{what}: {moves:,} moves for {cells:,} coverable cells, repetition "
               f"{fmt_pct((moves - cells) / cells if cells else 0.0, 1)}")
    t = Table(title=f"Repeated moves by planner phase, K = {args.robots}, {what}")
    for col in ("phase", "repeated moves", "share"):
        t.add_column(col, justify="right" if col != "phase" else "left")
    for key, v in sorted(total.items(), key=lambda kv: -kv[1]):
        t.add_row(key, f"{v:,}", fmt_pct(v / rep if rep else 0.0, 1))
    show_table(console, t, command, summary)
    t = Table(title=f"Repeated moves by trip, K = {args.robots}, {what}")
    for col in ("trip (route kind)", "its goal", "repeated moves", "share"):
        t.add_column(col, justify="right" if col == "repeated moves" or col == "share" else "left")
    for (kind, blocked), v in sorted(by_trip.items(), key=lambda kv: -kv[1]):
        goal = "-" if kind == "-" else ("ended OBSTACLE" if blocked else
                                        "a suspect's covered side" if kind == "verify" else "free")
        t.add_row(kind if kind != "-" else "none (local rule)", goal, f"{v:,}", fmt_pct(v / rep if rep else 0.0, 1))
    show_table(console, t, command, "a goal that ended OBSTACLE: a cell planned beyond a wall that "
               "only a bump found, reached by a trip")
    return 0


def _dispatch(sub: str, rest: Sequence[str], console: Console) -> int:
    if sub == "algorithm":
        return cmd_algorithm(rest, console)
    if sub == "engine":
        return cmd_engine(rest, console)
    if sub == "repeats":
        return cmd_repeats(rest, console)
    if sub == "team":
        from misc_world.bench.team import cmd_team

        return cmd_team(rest, console)
    if sub == "paper-family":
        from misc_world.bench.family import cmd_family

        return cmd_family(rest, console)
    if sub == "physics":
        return cmd_physics(rest, console)
    if sub in ("distributed", "viewer"):
        return cmd_delegated(sub, rest, console)
    if sub == "ros2":
        from misc_world.bench.ros2 import main as ros2_main

        return int(ros2_main(list(rest)) or 0)
    if sub == "micro":
        from misc_world.bench.micro import cmd_micro

        return cmd_micro(rest, console)
    if sub == "all":
        return cmd_all(rest, console)
    raise BenchError(f"misc-bench: unknown subcommand {sub!r} (use {', '.join(COMMANDS)})")


def main(argv: Sequence[str] | None = None) -> int:
    from misc_mapstore.cli_args import readers_may_go

    with readers_may_go():  # misc-bench ... | head: the measurement goes on, its --json is written
        return _main(list(sys.argv[1:] if argv is None else argv))


def _main(argv: list[str]) -> int:
    if argv and argv[0] in ("-h", "--help"):
        # for a terminal: a usage line first, the docstring's ``literal`` marks left out
        print(f"usage: misc-bench SUBCOMMAND [options]   ({', '.join(COMMANDS)})\n")
        print(__doc__.strip().replace("``", ""))
        return 0
    if not argv:  # before: the whole help, status 2
        print(f"misc-bench: give a subcommand: {', '.join(COMMANDS)} (misc-bench --help says what each "
              "measures)", file=sys.stderr)
        return 2
    from misc_world.floorplan.errors import MapError

    console = make_console()
    try:
        return _dispatch(argv[0], argv[1:], console)
    except (BenchError, MapError) as e:  # one line, naming the program and its subcommand (some said neither)
        print(error_line(argv[0], e), file=sys.stderr)
        return 2
    except SystemExit as e:  # --help of a subcommand
        return int(e.code or 0) if isinstance(e.code, int) else 0


if __name__ == "__main__":
    raise SystemExit(main())
