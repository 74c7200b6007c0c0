"""``misc-bench viewer``: what Rerun logging costs the in-process run (issue 6: at most 1.5 times).

The same run (map, robots, seed) is timed without any sink and with an .rrd sink attached (a
:class:`~misc_world.viz_run.RunLogger` on ``on_tick``), the second timing covering everything the
viewer adds: building the Viz and its file sink, the floor plan and blueprint, the throttled frames,
the forced final frame and closing (flushing) the file.  One warm-up run of each first (imports,
first-use costs), then ``repeat`` timed runs of each, interleaved; the medians and their ratio.

The logging costs about 20 ms per run whatever its length (Viz and file sink, blueprint, floor plan,
the final frame, flushing the file) plus a few microseconds per tick (events, one row of scalars, GATE
changes), so the ratio is highest on short runs: about 1.4 on the paper map (a 50 ms run), 1.15 on a
50x70 room (0.2 s).
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

MAX_RATIO = 1.5


def _config(map_name: str, robots: int, seed: int):
    from misc_world.floorplan import load
    from misc_world.inprocess import RunConfig
    from misc_world.starts import resolve_starts

    plan = load(map_name, None)
    return RunConfig(plan=plan, starts=resolve_starts(plan, robots, {}), map_name=map_name, seed=seed,
                     max_ticks=20000)  # misc-sim's default


def _time_plain(cfg) -> tuple[float, dict]:
    from misc_world.inprocess import run

    gc.collect()  # both timings start from the same heap state
    t0 = time.perf_counter()
    res = run(cfg)
    return time.perf_counter() - t0, res.report


def _time_logged(cfg, rrd: Path, recording_id: str) -> tuple[float, dict, int]:
    from misc_mapstore.viz import Viz
    from misc_world.inprocess import run
    from misc_world.viz_run import RunLogger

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


def main(argv: Sequence[str] | None = None) -> int:
    """``misc-bench viewer [--map M] [--robots K] [--repeat N] [--json]``; argv[0] may be "viewer".
    Exit status 1 when the ratio exceeds 1.5."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "viewer":
        argv = argv[1:]
    ap = argparse.ArgumentParser(prog="misc-bench viewer", description="Rerun logging overhead of the in-process run")
    ap.add_argument("--map", default="paper")
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    r = viewer_overhead(args.map, args.robots, repeat=args.repeat, seed=args.seed)
    print(json.dumps(r, indent=1) if args.json else format_result(r))
    return 0 if r["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
