"""``misc-bench viewer``: what Rerun logging costs the in-process run (the aim: at most 1.5 times);
``misc-bench viewer distributed``: the same for the distributed run, every process logging
(:func:`distributed_overhead`; on this 2-core shared machine the run itself, the world's clock, takes
about 1.1 times as long with ``--rrd run-{process}.rrd``; the whole ``misc-sim`` command about 1.5
times on the paper plan with the physics world (a 4 s command), 1.7 times on a 2.5 s grid-world run:
each of the 5 processes imports Rerun, about 0.6 s of CPU, before it joins the run).

The same run (map, robots, seed) is timed without any sink and with an .rrd sink attached (a
:class:`~misc_world.viz.run.RunLogger` on ``on_tick``), the second timing covering everything the
viewer adds: building the Viz and its file sink, the floor plan and blueprint, the throttled frames,
the forced final frame and closing (flushing) the file.  One warm-up run of each first (imports,
first-use costs), then ``repeat`` timed runs of each, interleaved; the medians and their ratio.

The logging costs about 20 ms per run whatever its length (Viz and file sink, blueprint, floor plan,
the final frame, flushing the file) plus a few microseconds per tick (events, one row of scalars, GATE
changes), so the ratio is highest on short runs: about 1.4 on the paper map (a 50 ms run), 1.15 on a
50x70 room (0.2 s).
"""

from __future__ import annotations

import gc
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

MAX_RATIO = 1.5


def _config(map_name: str, robots: int, seed: int):
    from misc_world.floorplan import load
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig

    plan = load(map_name, None)
    return RunConfig(plan=plan, starts=resolve_starts(plan, robots, {}), map_name=map_name, seed=seed,
                     max_ticks=20000)  # misc-sim's default


def _time_plain(cfg) -> tuple[float, dict]:
    from misc_world.launch.inprocess import run

    gc.collect()  # both timings start from the same heap state
    t0 = time.perf_counter()
    res = run(cfg)
    return time.perf_counter() - t0, res.report


def _time_logged(cfg, rrd: Path, recording_id: str) -> tuple[float, dict, int]:
    from misc_mapstore.viz.stream import Viz
    from misc_world.launch.inprocess import run
    from misc_world.viz.run import RunLogger

    gc.collect()
    t0 = time.perf_counter()
    viz = Viz.to_file(rrd, recording_id=recording_id, process="grid")
    logger = RunLogger(viz, cfg.plan)
    try:
        res = run(cfg, on_tick=logger)
        logger.finish(res)
    finally:
        logger.close()
    return time.perf_counter() - t0, res.report, logger.frames


def viewer_overhead(map: str = "paper", robots: int = 3, *, repeat: int = 3, seed: int = 0,  # noqa: A002
                    rrd_dir: str | Path | None = None) -> dict:
    """Median wall time of the in-process run without and with an .rrd sink attached, and the ratio.

    Returns ``{"map", "robots", "ticks", "repeat", "plain_s", "logged_s", "ratio", "max_ratio", "ok",
    "frames", "rrd_bytes", "plain_runs_s", "logged_runs_s"}``.
    """
    cfg = _config(map, robots, seed)
    with tempfile.TemporaryDirectory(prefix="misc-bench-viewer-", dir=rrd_dir) as tmp:
        rrd = Path(tmp) / "run.rrd"
        rid = f"misc-bench-viewer-{map}"
        _time_plain(cfg)  # warm-up: imports, caches
        _time_logged(cfg, rrd, rid)
        plain: list[float] = []
        logged: list[float] = []
        frames = 0
        report: dict = {}
        for _ in range(max(1, repeat)):
            t, report = _time_plain(cfg)
            plain.append(t)
            t, _, frames = _time_logged(cfg, rrd, rid)
            logged.append(t)
        size = rrd.stat().st_size if rrd.exists() else 0
    p, q = statistics.median(plain), statistics.median(logged)
    ratio = q / p if p > 0 else float("inf")
    return {
        "map": map, "robots": robots, "ticks": report.get("ticks"), "repeat": len(plain),
        "plain_s": round(p, 4), "logged_s": round(q, 4), "ratio": round(ratio, 3), "max_ratio": MAX_RATIO,
        "ok": ratio <= MAX_RATIO, "frames": frames, "rrd_bytes": size,
        "plain_runs_s": [round(x, 4) for x in plain], "logged_runs_s": [round(x, 4) for x in logged],
    }


def format_result(r: dict) -> str:
    return (f"viewer overhead on {r['map']} with {r['robots']} robots ({r['ticks']} ticks, median of {r['repeat']}): "
            f"without {r['plain_s'] * 1e3:.1f} ms, with .rrd {r['logged_s'] * 1e3:.1f} ms "
            f"({r['frames']} frames, {r['rrd_bytes'] / 1024:.0f} KiB): ratio {r['ratio']:.2f} "
            f"(limit {r['max_ratio']}: {'ok' if r['ok'] else 'TOO SLOW'})")


# ---- the distributed run: every process logging (misc-sim --rrd DIR/run-{process}.rrd)


def _sim_once(map_name: str, robots: int, world_engine: str, work: Path, tag: str, rrd: bool,
              timeout_s: float) -> tuple[float, float | None, dict | None, int]:
    """One ``misc-sim`` (store, world, one agent per robot), timed from outside: (command seconds, the
    report's run seconds, the report, bytes of .rrd written)."""
    import subprocess

    report = work / f"{tag}-report.json"
    report.unlink(missing_ok=True)
    rrd_dir = work / f"{tag}-rrd"
    cmd = [sys.executable, "-c", "import sys; from misc_world.launch.sim import main; sys.exit(main())",
           "--map", map_name, "--robots", str(robots), "--world-engine", world_engine, "--quiet",
           "--report", str(report), "--timeout", f"{timeout_s:.0f}", "--run", f"bench-viewer-{tag}"]
    if rrd:
        cmd += ["--rrd", str(rrd_dir / "run-{process}.rrd")]
    gc.collect()
    t0 = time.perf_counter()
    subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   timeout=timeout_s + 60, check=False)
    wall = time.perf_counter() - t0
    try:
        rep = json.loads(report.read_text())
    except (OSError, ValueError):
        rep = None
    size = sum(f.stat().st_size for f in rrd_dir.glob("*.rrd")) if rrd_dir.is_dir() else 0
    return wall, (rep or {}).get("wall_time_s"), rep, size


def distributed_overhead(map: str = "paper", robots: int = 3, *, repeat: int = 3,  # noqa: A002
                         world_engine: str = "physics", timeout_s: float = 300.0,
                         work_dir: str | Path | None = None, warmup: bool = True) -> dict:
    """The distributed run (``misc-sim``: mapstore, world and one agent process per robot over Zenoh on
    127.0.0.1, the world's engine ``world_engine``) without and with ``--rrd DIR/run-{process}.rrd``
    (every process logging to its own file), interleaved after one warm-up of each; medians of the
    whole command's wall time (``ratio``: start-up and shut-down included, where each process imports
    Rerun, about 0.6 s of CPU, a fixed cost that weighs most on a short run) and of the run itself
    (``run_ratio``: the world's clock from the start to the last tick, the report's ``wall_time_s``:
    what the planners feel).  ``ok`` when both are at most :data:`MAX_RATIO` and every run was
    complete.  ``warmup=False`` skips the warm-up runs (a test that checks the measurement works)."""
    with tempfile.TemporaryDirectory(prefix="misc-bench-viewer-dist-", dir=work_dir) as tmp:
        work = Path(tmp)
        if warmup:
            _sim_once(map, robots, world_engine, work, "warm-plain", False, timeout_s)
            _sim_once(map, robots, world_engine, work, "warm-rrd", True, timeout_s)
        plain, logged, plain_run, logged_run = [], [], [], []
        complete, ticks, size = True, None, 0
        for i in range(max(1, repeat)):
            for rrd, walls, runs in ((False, plain, plain_run), (True, logged, logged_run)):
                w, r, rep, n = _sim_once(map, robots, world_engine, work, f"{i}-{'rrd' if rrd else 'plain'}", rrd,
                                         timeout_s)
                walls.append(w)
                complete = complete and bool(rep and rep.get("complete"))
                if r is not None:
                    runs.append(r)
                if rep is not None:
                    ticks = rep.get("ticks")
                size = max(size, n)
    p, q = statistics.median(plain), statistics.median(logged)
    pr = statistics.median(plain_run) if plain_run else None
    qr = statistics.median(logged_run) if logged_run else None
    ratio = q / p if p > 0 else float("inf")
    run_ratio = qr / pr if pr and qr else None
    return {
        "variant": "distributed", "map": map, "robots": robots, "world_engine": world_engine, "ticks": ticks,
        "repeat": len(plain), "plain_s": round(p, 3), "logged_s": round(q, 3), "ratio": round(ratio, 3),
        "plain_run_s": round(pr, 3) if pr else None, "logged_run_s": round(qr, 3) if qr else None,
        "run_ratio": round(run_ratio, 3) if run_ratio else None, "max_ratio": MAX_RATIO,
        "ok": ratio <= MAX_RATIO and (run_ratio or 0.0) <= MAX_RATIO and complete, "complete": complete,
        "rrd_bytes": size,
        "plain_runs_s": [round(x, 3) for x in plain], "logged_runs_s": [round(x, 3) for x in logged],
    }


def format_distributed(r: dict) -> str:
    run = (f"; the run itself {r['plain_run_s'] * 1e3:.0f} ms vs {r['logged_run_s'] * 1e3:.0f} ms, ratio "
           f"{r['run_ratio']:.2f}" if r.get("run_ratio") else "")
    return (f"viewer overhead of the distributed run on {r['map']} with {r['robots']} robots "
            f"(--world-engine {r['world_engine']}, {r['ticks']} ticks, median of {r['repeat']}): misc-sim without "
            f"{r['plain_s']:.2f} s, with --rrd run-{{process}}.rrd {r['logged_s']:.2f} s "
            f"({r['rrd_bytes'] / 1024:.0f} KiB): ratio {r['ratio']:.2f}{run} "
            f"(limit {r['max_ratio']}: {'ok' if r['ok'] else 'TOO SLOW' if r['complete'] else 'RUN INCOMPLETE'})")


def main(argv: Sequence[str] | None = None, announce: Callable[[], None] | None = None) -> int:
    """``misc-bench viewer [distributed] [--map M] [--robots K] [--repeat N] [--world-engine E] [--json]``;
    argv[0] may be "viewer".  Without ``distributed``: the in-process run; with it: the distributed run,
    every process logging (:func:`distributed_overhead`).  Exit status 1 when a ratio exceeds 1.5.
    ``announce()`` is called once the options and the map are good, before the measurement (misc-bench's
    header: never before --help or a bad option's one line)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "viewer":
        argv = argv[1:]
    distributed = bool(argv) and argv[0] == "distributed"
    if distributed:
        argv = argv[1:]
    from misc_mapstore.cli_args import positive_int
    from misc_world.bench.common import Parser  # its errors: one line, status 2 (misc-bench's main)

    ap = Parser(prog="misc-bench viewer", usage="misc-bench viewer [distributed] [-h] [--map MAP] [--robots K] "
                "[--repeat N]\n                         [--seed N] [--world-engine {grid,physics}] [--json]",
                description="Rerun logging overhead of the in-process run, or with 'distributed' first of the "
                "distributed run (every process logging); exit status 1 when a ratio exceeds 1.5.")
    ap.add_argument("--map", default="paper", help="map of the runs (default paper)")
    ap.add_argument("--robots", type=positive_int, default=3, metavar="K", help="robots of each run (default 3)")
    ap.add_argument("--repeat", type=positive_int, default=3, metavar="N",
                    help="runs with and without logging; medians are printed (default 3)")
    ap.add_argument("--seed", type=int, default=0, metavar="N",
                    help="in-process: recorded in the runs (default 0; nothing in a run draws random numbers)")
    ap.add_argument("--world-engine", choices=("grid", "physics"), default="physics",
                    help="distributed: the world's engine (default physics, misc-sim's)")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    from misc_world.floorplan import load

    load(args.map)  # a bad map: its one line (MapError) now, not a traceback or a failed run of misc-sim
    if announce is not None:
        announce()
    if distributed:
        r = distributed_overhead(args.map, args.robots, repeat=args.repeat, world_engine=args.world_engine)
        print(json.dumps(r, indent=1) if args.json else format_distributed(r))
        return 0 if r["ok"] else 1
    r = viewer_overhead(args.map, args.robots, repeat=args.repeat, seed=args.seed)
    print(json.dumps(r, indent=1) if args.json else format_result(r))
    return 0 if r["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
