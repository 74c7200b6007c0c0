"""QA round 7 (session 12): what a new user met, against the real programs (processes on 127.0.0.1)."""

from __future__ import annotations

from conftest import MAPS, module_cmd

SIM = "misc_world.launch.sim"
WORLD = "misc_world.node.cli"
STORE = "misc_world.launch.mapstore"


def _one_line(procs, name: str, p, status: int = 2) -> str:
    assert p.wait(timeout=60) == status, procs.log(name)[-3000:]
    lines = procs.log(name).strip().splitlines()
    assert len(lines) == 1, lines[:5]
    return lines[0]


def test_geometric_plans_with_huge_numbers_deep_nesting_or_a_unicode_start_id_are_one_line(procs, tmp_path):
    # before: misc-world show, misc-sim (both engines) printed tracebacks (status 1): OverflowError of a
    # 400-digit integer, RecursionError of arrays nested 100,000 deep, ValueError of int('²'); misc-mapstore
    # printed 'int too large to convert to float' without the file
    cases = {
        "big.json": ('{"size": [' + "9" * 400 + ', 60]}', "size must be [width, height] of two positive numbers"),
        "digits.json": ('{"size": [' + "9" * 5000 + ', 60]}', "bad JSON: a number of thousands of digits"),
        "deep.json": ('{"size": [100, 60], "x": ' + "[" * 100000 + "]" * 100000 + "}", "bad JSON: nested too deep"),
        "sup.json": ('{"size": [100, 60], "starts": {"\u00b2": [5, 5]}}', "start id '\u00b2' must be a positive integer"),
    }
    for name, (text, words) in cases.items():
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        runs = {"show": (WORLD, "show", str(path)),
                "grid": (SIM, "--engine", "grid", "--map", str(path), "--robots", "1"),
                "sim": (SIM, "--map", str(path), "--robots", "1", "--log-dir", str(tmp_path / f"logs-{name}")),
                "store": (STORE, "--listen", "tcp/127.0.0.1:0", "--run", "qa7", "--map", str(path))}
        for how, (module, *argv) in runs.items():
            tag = f"{how}-{name}"
            line = _one_line(procs, tag, procs.start(tag, module_cmd(module, *argv)))
            assert f"{path}: " in line and words in line, (tag, line)
        assert not (tmp_path / f"logs-{name}" / "mapstore.log").exists()  # said before anything started


def test_a_plan_whose_start_id_has_forty_digits_is_refused_at_once_by_misc_world_show(procs, tmp_path):
    # before: show took the largest mark as its robot count and made 10^40 ids first: it hung, its memory
    # growing, until killed
    path = tmp_path / "long.json"
    k = "1" * 40
    path.write_text('{"size": [200, 100], "starts": {"' + k + '": [10, 10]}}')
    line = _one_line(procs, "show", procs.start("show", module_cmd(WORLD, "show", str(path))))
    assert line == (f"misc-world: error: {path}: {k} robots do not fit on the map's largest free region "
                    "(50 free cells): use --robots 50"), line


def test_a_robot_given_two_starts_is_refused_by_misc_sim_and_misc_world(procs, tmp_path):
    # before: the last --start won without a word (--kill and --add given twice were refused)
    rooms = str(MAPS / "rooms.txt")
    want = ("robot 1 is given two starts (--start 1=1,1 and --start 1=2,2): give one --start per robot id "
            "(see --help)")
    runs = {"sim": (SIM, "--map", rooms, "--robots", "2", "--log-dir", str(tmp_path / "logs")),
            "grid": (SIM, "--engine", "grid", "--map", rooms, "--robots", "2"),
            "show": (WORLD, "show", rooms),
            "world": (WORLD, "run", "--map", rooms, "--robots", "2", "--connect", "tcp/127.0.0.1:9")}
    for how, (module, *argv) in runs.items():
        line = _one_line(procs, how, procs.start(how, module_cmd(module, *argv, "--start", "1=1,1",
                                                                 "--start", "1=2,2")))
        prog = "misc-sim" if module == SIM else "misc-world"
        assert line == f"{prog}: error: {want}", (how, line)
    assert not (tmp_path / "logs" / "mapstore.log").exists()


def test_serve_viewer_takes_only_a_port_whose_next_one_is_a_port(procs, tmp_path):
    # before: --serve-viewer 70000 (or 65535: its gRPC proxy on 65536) was taken; the run went on without
    # the viewer, saying 'Rerun logging disabled: OverflowError: out of range integral type conversion'
    for i, port in enumerate(("70000", "65535", "0", "-1")):
        p = procs.start(f"sim{i}", module_cmd(SIM, "--map", str(MAPS / "rooms.txt"), "--robots", "1",
                                              "--serve-viewer", port, "--log-dir", str(tmp_path / "logs")))
        line = _one_line(procs, f"sim{i}", p)
        assert line == (f"misc-sim: error: argument --serve-viewer: must be a port 1-65534 (the gRPC proxy takes "
                        f"PORT + 1), got '{port}' (see --help)"), line
    p = procs.start("agent", module_cmd("misc_agent.agent", "--robot", "1", "--serve-viewer", "65535"))
    assert "must be a port 1-65534" in _one_line(procs, "agent", p)
    assert not (tmp_path / "logs" / "mapstore.log").exists()


def test_store_stats_interval_must_be_a_positive_number(procs):
    # before: --stats -1 was taken and printed a stats line every 0.2 s (the store's loop), --stats nan none
    for i, every in enumerate(("-1", "nan", "0")):
        p = procs.start(f"store{i}", module_cmd(STORE, "--rows", "3", "--cols", "3", "--listen", "tcp/127.0.0.1:0",
                                                "--run", f"qa7s{i}", "--stats", every))
        line = _one_line(procs, f"store{i}", p)
        assert line == (f"misc-mapstore: error: argument --stats: must be a finite number > 0, got '{every}' "
                        "(see --help)"), line
