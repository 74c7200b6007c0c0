"""``misc-world run``: the world process wired from its options: the floor plan, the engine, the core,
the Zenoh session, the Rerun view (only with a viewer option) and the :class:`WorldNode`.  Exit status
0 when coverage is complete, 1 otherwise, 2 on bad input."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time

import zenoh

from misc_mapstore.cli_args import outputs_error
from misc_mapstore.lifeline import stop_on_signals
from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.cells import robot_order
from misc_mapstore.protocol.keys import Keys
from misc_mapstore.viz.options import has_viewer_options
from misc_mapstore.zenoh_cfg import (
    ListenError,
    config_from_args,
    default_connect,
    open_retry,
    token_runs,
    waiting_for_router,
)
from misc_world.core.metrics import RunRecorder
from misc_world.core.world import WorldCore
from misc_world.floorplan.plan import FloorPlan
from misc_world.node.node import WorldNode
from misc_world.node.options import options_from_args


def build_engine(plan: FloorPlan, name: str):
    """The body simulation by name: ``grid`` (exact) or ``physics`` (pymunk)."""
    if name == "grid":
        from misc_world.engines.grid import GridWorld

        return GridWorld(plan)
    from misc_world.engines.physics import PhysicsWorld

    return PhysicsWorld(plan)


def store_grid_mismatch(session, keys: Keys, plan: FloorPlan, map_name: str, timeout: float = 5.0) -> str | None:
    """Why the run's store (if one answers already) cannot serve a new world's run, or None: it holds a map
    of another size than ``plan`` (a store started with another --map took the robots' deltas of this
    one without a word, some rejected, the rest on the wrong cells, while the run itself completed), or
    a map robots have written already (an earlier run's, replayed from its --data-dir: the robots found
    it covered and stopped, the run incomplete)."""
    try:
        for r in session.get(keys.map, timeout=timeout):
            if r.ok is None:
                continue
            d = json.loads(r.ok.payload.to_bytes())
            rows, cols = int(d["rows"]), int(d["cols"])
            if (rows, cols) != (plan.rows, plan.cols):
                return (f"the store of run {keys.run} holds a {rows} x {cols} grid but {map_name} is "
                        f"{plan.rows} x {plan.cols}: start the store with the same --map (and --robot-diameter)")
            writers = sorted(d.get("versions") or {}, key=robot_order)
            if writers:  # robots would find the cells covered already and stop: a run that cannot complete
                return (f"the store of run {keys.run} holds an earlier run's map (written by {', '.join(writers)}; "
                        "the store kept running, or replayed it from its --data-dir): a new world needs a new run "
                        "id (--run), or a new store on an empty --data-dir")
            return None
    except Exception:  # noqa: BLE001 - no store yet, or an answer we cannot read: nothing to compare
        return None
    return None


STORE_WAIT_S = 2.0  # a store started with (or just after) the world: its router is up before its token


def store_missing(session, keys: Keys, timeout: float = 1.0, wait: float = STORE_WAIT_S) -> str | None:
    """A warning when no store holds its liveliness token on the world's run (a --run typo: the robots
    then share the map with no store, nothing persists it and no viewer of the store shows it), naming
    the runs whose stores are on this router; None when the run's store is up (or cannot be asked).
    The token is asked for again for up to ``wait`` seconds: a store's router listens before its token
    is declared (it first checks that the run has no other store), and a world started with the store,
    or just before it, that reached the router in that moment warned for nothing."""
    end = time.monotonic() + wait
    while True:
        try:
            up, runs = token_runs(session, keys.store_token, keys.run, timeout)
        except Exception:  # noqa: BLE001 - no answer: nothing to say
            return None
        if up:
            return None
        if time.monotonic() >= end:
            break
        time.sleep(0.2)
    seen = (f"; this router has the store of run {', '.join(runs)}: check --run" if runs
            else "; start misc-mapstore --run " + keys.run + " on this router")
    return (f"warning: no store on run {keys.run} (liveliness token {keys.store_token}): the robots share the map "
            f"without one and nothing keeps it{seen}")


def say_when_the_store_comes(session, keys: Keys):
    """After the warning of :func:`store_missing`: one line when the run's store comes up after all (it was
    started later), so the warning is not the last word; returns the liveliness subscriber."""
    said = []

    def on_token(sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT and not said:
            said.append(True)
            print(f"misc-world: the store of run {keys.run} is up now (liveliness token {sample.key_expr}): it "
                  "takes the map from the robots", file=sys.stderr, flush=True)

    return session.liveliness().declare_subscriber(keys.store_token, on_token, history=True)


def second_world(node, run: str) -> bool:
    """Another world's token is up on ``run``: said in one line (the caller then exits 2)."""
    other = node.other_world()
    if other is not None:
        print(f"misc-world: run {run} already has a world (liveliness token {other} is up); not starting "
              "a second one", file=sys.stderr)
    return other is not None


def run_main(args: argparse.Namespace) -> int:
    """Run the world of ``misc-world run``'s parsed ``args``."""
    from misc_world.floorplan import MapError, grid_shape_of, load

    default_connect(args)  # none given: the store's router on this machine, tcp/127.0.0.1:7447
    opts = options_from_args(args)
    logging.basicConfig(level=opts.log_level, format="%(asctime)s world %(levelname)s %(message)s")
    try:
        shape = grid_shape_of(opts.map, opts.robot_diameter)  # a geometric plan's: refused before it is built
        if shape is not None and (err := wire.grid_size_error(*shape)) is not None:
            raise ValueError(err)
        plan = load(opts.map, opts.robot_diameter)
        if (err := wire.grid_size_error(plan.rows, plan.cols)) is not None:
            raise ValueError(err)
        for rid, cell in opts.starts.items():
            if not plan.is_free(cell):
                raise ValueError(f"--start {rid}={cell[0]},{cell[1]}: cell is blocked or outside the map")
        # said now, not after the run (--rrd: a warning and no recording; --mcap: misc-world's CLI)
        if (why := outputs_error((("--report", opts.report), ("--rrd", getattr(args, "rrd", None))))) is not None:
            raise ValueError(why)
        keys = Keys(opts.run)
        conf = config_from_args(args, default_mode=opts.mode)
    except (MapError, ValueError) as e:
        print(f"misc-world: {e}", file=sys.stderr)
        return 2
    for note in plan.notes:
        print(f"misc-world: note: {opts.map}: {note}", file=sys.stderr)
    engine = build_engine(plan, opts.engine)
    recorder = RunRecorder(plan, map_name=str(opts.map), engine=opts.engine, clock=opts.clock, seed=opts.seed,
                           policy=opts.policy)
    core = WorldCore(plan, engine, recorder)
    try:
        session = open_retry(conf, args.connect_timeout, waiting=waiting_for_router(
            "misc-world", args.connect, args.connect_timeout, "--connect-timeout"))
    except ListenError as e:  # its --listen port is taken: one line at once, bad input
        print(f"misc-world: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:  # nothing to connect to: one line, no traceback (as misc-agent)
        print(f"misc-world: {e}", file=sys.stderr)
        return 1
    view = None
    if has_viewer_options(args):  # Rerun is imported only then, and in the background (WorldRerun)
        from misc_world.viz.world import WorldRerun

        view = WorldRerun(args, session, keys, plan, opts.run)
    node = WorldNode(session, plan, core, opts, on_tick=view)

    if second_world(node, opts.run):
        session.close()
        return 2
    missing = store_missing(session, keys)  # asked first: a store coming up now is then compared too
    mismatch = store_grid_mismatch(session, keys, plan, str(opts.map))
    if mismatch is not None:
        print(f"misc-world: {mismatch}", file=sys.stderr)
        session.close()
        return 2
    # asked again just before our token is declared: the store's checks above take up to STORE_WAIT_S (no
    # store on the run), and a second world started within that time found no token either; both ran the
    # run, each giving the robots bodies and observations (found by QA round 6)
    if second_world(node, opts.run):
        session.close()
        return 2
    store_watch = None
    if missing is not None:  # said, and the run goes on (the store may come: then that is said too)
        print(f"misc-world: {missing}", file=sys.stderr, flush=True)
        store_watch = say_when_the_store_comes(session, keys)
    old = stop_on_signals(node.stop_event)
    try:
        node.declare()
        rep = node.run()
        if view is not None:
            view(node, force=True)
    finally:
        if store_watch is not None:
            store_watch.undeclare()
        node.close()
        if view is not None:
            view.close()
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0 if rep.get("complete") else 1
