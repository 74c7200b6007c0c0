"""docs/protocol.md is the contract for agents in other languages: every schema the code knows, every
key, and each example decodes as the message it illustrates."""

from __future__ import annotations

import dataclasses
import json
import re

import msgpack
from conftest import ROOT

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol import jsonview
from misc_mapstore.protocol.keys import Keys

DOC = ROOT / "docs" / "protocol.md"
HEADING = re.compile(r"^### (.+)$", re.M)
SCHEMA = re.compile(r"`([a-z-]+)/(\d+)`")


def sections() -> list[tuple[list[str], list[str]]]:
    """(schemas named in the heading, json example blocks) per ``###`` section."""
    text = DOC.read_text()
    heads = list(HEADING.finditer(text))
    out = []
    for i, h in enumerate(heads):
        body = text[h.end():heads[i + 1].start() if i + 1 < len(heads) else len(text)]
        names = [f"{m.group(1)}/{m.group(2)}" for m in SCHEMA.finditer(h.group(1))]
        out.append((names, re.findall(r"```json\n(.*?)\n```", body, re.S)))
    return out


def test_every_schema_the_code_knows_is_documented():
    text = DOC.read_text()
    known = sorted(wire.SCHEMAS.values())
    assert len(known) >= 13
    for schema in known:
        if schema == "misc-announce":  # only ever nested
            assert "`misc-announce`" in text
            continue
        assert f"`{schema}/{wire.VERSION}`" in text, f"{schema} is not in docs/protocol.md"
    assert "`misc-report/1`" in text
    assert f"`{jsonview.MAP_SCHEMA}/{jsonview.MAP_VERSION}`" in text
    for code, name in ((0, "UNKNOWN"), (1, "PLANNED"), (2, "OBSTACLE"), (3, "COVERED")):
        assert f"| `{code}` | {name} |" in text


def test_every_key_is_documented():
    text = DOC.read_text()
    k = Keys("R")
    keys = [k.robot_token("<id>"), k.delta("<id>"), k.action("<id>"), k.gates("<id>"), k.spawn("<id>"),
            k.obs("<id>"), k.tick, k.progress, k.report, k.ctl, k.world_token, k.map, k.sync, k.store_token]
    for key in keys:
        assert f"| `{key}` |" in text, key


def test_each_example_decodes_as_its_message():
    by_schema = {f"{s}/{wire.VERSION}": t for t, s in wire.SCHEMAS.items()}
    checked = 0
    for names, blocks in sections():
        known = [n for n in names if n in by_schema]
        for name, block in zip(known, blocks, strict=False):
            typ = by_schema[name]
            d = json.loads(block)
            assert set(d) == {f.name for f in dataclasses.fields(typ)}, (name, sorted(d))
            if isinstance(d.get("cells"), list) and d["cells"] and isinstance(d["cells"][0], str):
                d["cells"] = jsonview.parse_grid_text(d["cells"], d["rows"], d["cols"])
            schema, v = name.split("/")
            raw = msgpack.packb({**d, "schema": schema, "v": int(v)}, use_bin_type=True)
            wire.decode(raw, typ)  # raises on any mismatch of types or ranges
            checked += 1
    assert checked >= 12, checked


def test_the_map_example_is_what_the_store_answers():
    from misc_mapstore.protocol.lattice import Snapshot

    (block,) = next(b for names, b in sections() if names == ["misc-map/1"])
    d = json.loads(block)
    cells = jsonview.parse_grid_text(d["cells"], d["rows"], d["cols"])
    assert jsonview.map_json(Snapshot(d["rows"], d["cols"], cells, d["versions"])) == d


def test_the_paper_run_examples_have_the_paper_plans_figures():
    """The examples of a paper run (the report names the map; progress and status show its 3 robots)
    and deploy/README's sample output of the paper run carry the built-in plan's own figures: its
    coverable cells (``misc-world show paper``), grid and robot 1's start."""
    from misc_world.floorplan import load
    from misc_world.floorplan.groundtruth import coverable
    from misc_world.floorplan.starts import resolve_starts

    plan = load("paper")
    starts = resolve_starts(plan, 3)
    n = int(coverable(plan, list(starts.values())).sum())
    examples = [json.loads(b) for _, blocks in sections() for b in blocks]
    report = next(d for d in examples if d.get("schema") == "misc-report/1")
    assert report["map"] == "paper"
    assert report["coverable_cells"] == report["covered_cells"] == n
    assert report["grid"] == {"rows": plan.rows, "cols": plan.cols, "cell_size": plan.cell_size}
    r1 = report["robots"]["1"]
    assert r1["start"] == list(starts["1"]) == r1["path"][0]
    with_coverable = [d for d in examples if "coverable" in d]
    assert len(with_coverable) >= 2  # misc-progress/1 and the status answer
    for d in with_coverable:
        assert d["coverable"] == n, d
        if d.get("coverage") is not None:
            assert d["coverage"] == round(d["covered"] / n, 6), d
    sample = re.findall(r"covered=(\d+)/(\d+)", (ROOT / "deploy" / "README.md").read_text())
    assert sample and all(int(a) == int(b) == n for a, b in sample), sample


def _example(schema: str) -> dict:
    """The example of ``schema``: in a section on a request and its reply, the n-th block is the n-th
    schema's of the heading."""
    names, blocks = next((names, b) for names, b in sections() if schema in names)
    return json.loads(blocks[names.index(schema)])


def test_the_paper_run_examples_are_that_runs_messages():
    """The examples of robot 1 on the paper plan (spawn reply, obs, tick, action, delta, gates,
    progress and status at tick 120, report) are what the lockstep paper run with 3 robots says
    (runs are reproducible bit for bit; the in-process grid run takes the same decisions): before,
    they put robot 1 on wall cells ([34, 0], [33, 0]) and at a start the report contradicted, and the
    progress had more moves at tick 120 than three robots can make."""
    from misc_mapstore.protocol.messages import SpawnReply, Tick
    from misc_world.floorplan import load
    from misc_world.floorplan.starts import resolve_starts
    from misc_world.launch.inprocess import RunConfig, run

    plan = load("paper")
    seen: dict = {}

    def on_tick(tick, core, grid, planners):
        if tick == 12:
            seen["tick"] = wire.encode(core.tick_message())
            seen["obs"] = wire.encode(core.observation("1"))
        if tick == 120:
            rec = core.recorder
            seen["progress"] = (rec.covered_count, rec.coverable_count, rec.total_moves)

    result = run(RunConfig(plan=plan, starts=resolve_starts(plan, 3), map_name="paper"), on_tick=on_tick)
    report = result.report
    rows, cols = plan.rows, plan.cols

    def free(cell):
        assert plan.is_free(tuple(cell)), cell

    spawn = _example("misc-spawn-reply/1")
    wire.decode(msgpack.packb({**spawn, "schema": "misc-spawn-reply", "v": 1}), SpawnReply)
    assert spawn["cell"] == report["robots"]["1"]["start"]
    assert (spawn["rows"], spawn["cols"], spawn["cell_size"]) == (rows, cols, plan.cell_size)
    obs = _example("misc-obs/1")
    assert obs == jsonview.describe(seen["obs"])["fields"]  # as misc-ctl watch prints it
    assert spawn["heading"] == _example("misc-tick/1")["robots"]["1"]["announce"]["heading"]
    tick = wire.decode(seen["tick"], Tick)
    doc_tick = _example("misc-tick/1")
    assert (doc_tick["tick"], doc_tick["sim_time"], doc_tick["done"]) == (tick.tick, tick.sim_time, tick.done)
    assert doc_tick["live"] == list(tick.live) and doc_tick["failed"] == list(tick.failed)
    assert set(doc_tick["robots"]) == set(tick.robots)
    for rid in tick.robots:
        assert doc_tick["robots"][rid]["announce"] == jsonview.describe(seen["tick"])["fields"]["robots"][rid]["announce"]
        for _seq, cells in doc_tick["robots"][rid]["deltas"]:
            for r, c, state in cells:
                assert plan.is_free((r, c)) == (state != 2), (rid, r, c, state)
    action = _example("misc-action/1")
    assert action["announce"]["cell"] == obs["cell"] and action["announce"]["start"] == spawn["cell"]
    for r, c, state in action["cells"] + _example("misc-delta/1")["cells"]:
        assert plan.is_free((r, c)) == (state != 2), (r, c, state)
    for cell in _example("misc-gates/1")["cells"]:
        free(cell)
    covered, coverable, moves = seen["progress"]
    progress = _example("misc-progress/1")
    assert (progress["tick"], progress["covered"], progress["coverable"], progress["total_moves"]) == \
        (120, covered, coverable, moves)
    status = _example("misc-control/1")  # the control request; the status answer is the next block
    assert status["command"] in wire.CONTROL_COMMANDS
    answer = next(json.loads(b) for _, blocks in sections() for b in blocks if '"rejected_why"' in b)
    assert (answer["tick"], answer["covered"], answer["total_moves"]) == (120, covered, moves)
    doc_report = _example("misc-report/1")
    for k in ("coverable_cells", "covered_cells", "total_moves", "repeated_moves", "repetition_rate",
              "paper_repetition_rate", "makespan_ticks", "complete", "walled_off_cells", "uncovered"):
        assert doc_report[k] == report[k], k
    r1 = report["robots"]["1"]
    assert (doc_report["robots"]["1"]["moves"], doc_report["robots"]["1"]["status"]) == (r1["moves"], r1["status"])


def test_the_delta_bytes_example_is_the_codecs_encoding():
    text = DOC.read_text()
    m = re.search(r"\(`(85 [^`]+)`\s+in\s+bytes", text)
    assert m, "the bytes example of misc-delta/1"
    raw = b"".join(bytes.fromhex(t) if re.fullmatch(r"[0-9a-f]{2}", t) else t.encode() for t in m.group(1).split())
    example = json.loads(re.search(r'```\n(\{"schema": "misc-delta".*?)\n```', text, re.S).group(1))
    assert raw == msgpack.packb(example, use_bin_type=True) or msgpack.unpackb(raw) == example
    body = {k: v for k, v in example.items() if k not in ("schema", "v")}
    assert raw == wire.encode(wire.Delta(body["writer"], body["seq"], tuple(map(tuple, body["cells"]))))


def test_the_progress_on_the_wire_is_the_encoders_bytes():
    """The line 'On the wire, as compact JSON: `{...}`' is how the world's encoder writes the example
    (it said spaced JSON, which the world never sends)."""
    from misc_mapstore.protocol.messages import Progress

    text = DOC.read_text()
    m = re.search(r"On the wire, as compact JSON[^`]*`(\{[^`]*),\.\.\.\}`", text)
    assert m, "the progress's wire form"
    d = _example("misc-progress/1")
    wire_bytes = jsonview.encode_json(Progress(**{**d, "live": tuple(d["live"]), "failed": tuple(d["failed"])}))
    assert wire_bytes.decode().startswith(m.group(1) + ","), (m.group(1), wire_bytes)
