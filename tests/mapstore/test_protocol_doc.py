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
