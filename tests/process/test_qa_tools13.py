"""QA of the tools as an outsider uses them (session 13): --help texts, misc-bench's bad input, misc-ros2
joining a run under way, misc-ctl watch; real programs, processes over Zenoh on 127.0.0.1."""

from __future__ import annotations

import re

from conftest import module_cmd, wait_until

AGENT = "misc_agent.agent"
CTL = "misc_world.launch.ctl"
SIM = "misc_world.launch.sim"
STORE = "misc_world.launch.mapstore"
ROS2 = "misc_world.ros2.node"
BENCH = "misc_world.bench.main"


def _help(procs, tag: str, module: str, *argv: str) -> str:
    p = procs.start(tag, module_cmd(module, *argv, "--help"))
    assert p.wait(timeout=60) == 0, procs.log(tag)[-2000:]
    return procs.log(tag)


def _options(text: str) -> dict[str, str]:
    """Each long option of an argparse --help and its help text (joined over its lines; '' when it has none)."""
    out: dict[str, str] = {}
    cur = None
    for line in text.splitlines():
        if re.match(r"^  -", line):
            head, _, words = line.strip().partition("  ")
            names = re.findall(r"--[\w-]+", head)
            cur = names[-1] if names else None
            if cur is not None:
                out[cur] = words.strip()
        elif cur is not None and line.startswith(" " * 8) and line.strip():
            out[cur] = (out[cur] + " " + line.strip()).strip()
        else:
            cur = None
    return out


def test_every_zenoh_mode_option_says_its_default(procs):
    # before: "--mode {peer,client,router}  zenoh session mode" in misc-agent, misc-ctl and misc-mapstore,
    # whose defaults differ (client / peer, client, router / peer), and misc-mapstore's --robot-diameter
    # said "cell size for --map", misc-ros2's "as the run's", without the default
    expect = {"agent": (AGENT, "client, or peer when --listen or --zenoh-config comes without --connect"),
              "ctl": (CTL, "(default: client)"),
              "store": (STORE, "router; peer with --connect"),
              "ros2": (ROS2, "(default client)")}
    for tag, (module, words) in expect.items():
        opts = _options(_help(procs, tag, module))
        assert words in opts["--mode"], (tag, opts["--mode"])
        if tag in ("store", "ros2"):
            assert "default 18" in opts["--robot-diameter"], (tag, opts["--robot-diameter"])


def test_misc_ctl_subcommands_explain_their_robot_argument_and_defaults(procs):
    # before: 'positional arguments:\n  robot' with no word, no description of kill / add / status, --hold's
    # default unsaid
    for sub in ("kill", "add"):
        text = _help(procs, f"ctl-{sub}", CTL, sub)
        assert re.search(r"^  robot\s+robot id", text, re.M), text
        assert text.split("\n\n")[1].strip()[0].isupper(), text  # a description under the usage
    assert "(default 0" in _options(procs.log("ctl-add"))["--hold"]
    assert "JSON" in _help(procs, "ctl-status", CTL, "status")


def test_every_misc_bench_option_is_explained(procs):
    # before: repeats --robots, physics --seed, viewer --map/--robots/--repeat/--seed, ros2 --map/--robots/
    # --repeat, all --big-robots/--physics-ticks had no help at all; viewer's usage did not show 'distributed'
    subs = ["algorithm", "repeats", "paper-family", "team", "engine", "physics", "distributed", "viewer",
            "ros2", "micro", "all"]
    bare = {}
    for sub in subs:
        text = _help(procs, f"help-{sub}", BENCH, sub)
        assert text.lstrip().startswith(f"usage: misc-bench {sub}"), (sub, text[:300])  # no header before it
        bare[sub] = [opt for opt, words in _options(text).items() if not words]
    assert not any(bare.values()), bare
    assert "usage: misc-bench viewer [distributed]" in procs.log("help-viewer")


def test_misc_bench_repeats_and_viewer_refuse_bad_options_in_one_line(procs):
    # before: repeats printed argparse's usage and error (3 lines), --robots 0 measured no robot (status 0)
    # and --random -1 ran as 0; viewer printed its measurement header before a bad option's line
    cases = {"rep-x": (["repeats", "--robots", "x"], "argument --robots: not an integer: 'x'"),
             "rep-0": (["repeats", "--robots", "0"], "argument --robots: must be >= 1, got '0'"),
             "rep-neg": (["repeats", "--random", "-1"], "argument --random: must be >= 0, got '-1'"),
             "fam-neg": (["repeats", "--family", "-2"], "argument --family: must be >= 0, got '-2'"),
             "viewer": (["viewer", "--robots", "0"], "argument --robots: must be >= 1, got '0'"),
             "viewer-map": (["viewer", "distributed", "--map", "nosuch"], "nosuch: no such map file")}
    for tag, (argv, words) in cases.items():
        p = procs.start(tag, module_cmd(BENCH, *argv))
        assert p.wait(timeout=60) == 2, procs.log(tag)[-2000:]
        lines = procs.log(tag).strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"misc-bench {argv[0]}: {words}"), (tag, lines[:5])


def test_misc_ros2_joining_a_run_under_way_stamps_its_first_map_with_the_runs_tick(system, procs, tmp_path):
    # before: the first /misc/map of a view started at tick ~20 (the store's map of that tick, synced at
    # once) was stamped 0, the run's start, in the recording: a bag showed tick-20 coverage at time 0
    from rosbags.rosbag2 import Reader

    from misc_world.ros2.msgs import Ros

    s = system("paper", robots=2, world_args=("--clock", "realtime", "--rtf", "4"))
    s.start_all()
    s.wait_tick(20, timeout=60)
    joined = s.tick
    mcap = tmp_path / "late.mcap"
    p = procs.start("ros2", module_cmd(ROS2, "--connect", s.ep, "--run", s.run, "--map", "paper", "--mcap",
                                       str(mcap), "--no-topics", "--linger", "0", "--timeout", "2"))
    assert p.wait(timeout=30) == 1, procs.log("ros2")[-2000:]  # --timeout before the report: status 1, recorded
    ros = Ros("jazzy")
    with Reader(mcap) as r:
        first = next(ros.deserialize(d, c.msgtype) for c, _, d in r.messages() if c.topic == "/misc/map")
    stamp = first.header.stamp.sec + first.header.stamp.nanosec * 1e-9
    assert stamp >= joined * 0.5, (stamp, joined)
    assert (first.data == 0).sum() > 0  # COVERED cells: it is the map of the run under way


def test_ctl_watch_says_a_delete_is_one_and_shows_a_text_payload(system, procs):
    # before: a z_delete on a watched key printed {"schema":null,"error":"not msgpack: ValueError: Unpack failed:
    # incomplete input","bytes":0}, as if someone had put a broken empty message; a z_put of text only its error
    import json
    import signal

    import zenoh

    from misc_mapstore.zenoh_cfg import session_config

    s = system("tee1", robots=1)
    s.start_store()
    w = procs.start("watch", module_cmd(CTL, "--connect", s.ep, "--run", s.run, "watch", f"misc/{s.run}/robot/9/**"))
    wait_until(lambda: "misc-ctl: watching misc/" in procs.log("watch"), 30, what="watch to subscribe")
    with zenoh.open(session_config("client", connect=[s.ep])) as z:
        z.put(f"misc/{s.run}/robot/9/delta", "Put from Python!")
        z.delete(f"misc/{s.run}/robot/9/delta")
        wait_until(lambda: procs.log("watch").count("\n{") >= 2, 10, what="two lines from watch")
    w.send_signal(signal.SIGINT)
    assert w.wait(timeout=20) == 0
    lines = [json.loads(ln) for ln in procs.log("watch").splitlines() if ln.startswith("{")]
    assert lines[0]["schema"] is None and lines[0]["text"] == "Put from Python!" and "error" in lines[0], lines
    assert lines[1] == {"key": f"misc/{s.run}/robot/9/delta", "kind": "delete"}, lines


def test_a_report_put_by_an_outsider_ends_neither_misc_sim_nor_its_ros2_view(procs, tmp_path, port):
    # before: z_put -k misc/R/report -p '{"schema":"misc-report/1"}' during a run made misc-sim stop every
    # process and die in its summary (KeyError: 'map', status 1, no report); its misc-ros2 ended at once,
    # its recording cut short at the put
    import json

    import numpy as np
    import zenoh
    from rosbags.rosbag2 import Reader

    from misc_mapstore.protocol.keys import Keys
    from misc_mapstore.zenoh_cfg import session_config
    from misc_world.ros2.msgs import Ros

    ep, run = f"tcp/127.0.0.1:{port}", f"fk{port}"
    report, mcap = tmp_path / "r.json", tmp_path / "run.mcap"
    sim = procs.start("sim", module_cmd(SIM, "--map", "tee1", "--robots", "2", "--world-engine", "grid", "--clock",
                                        "realtime", "--rtf", "16", "--listen", ep, "--run", run, "--report",
                                        str(report), "--mcap", str(mcap), "--log-dir", str(tmp_path / "simlogs")))
    keys = Keys(run)
    wait_until(lambda: "misc-sim: run " in procs.log("sim") or sim.poll() is not None, 30, what="misc-sim's start")
    with zenoh.open(session_config("client", connect=[ep])) as z:
        def ticking():
            for r in z.get(keys.progress, timeout=1.0):
                if r.ok is not None and json.loads(r.ok.payload.to_bytes())["tick"] >= 5:
                    return True
            return sim.poll() is not None
        wait_until(ticking, 60, what="the run's tick 5")
        z.put(keys.report, '{"schema":"misc-report/1"}')
        assert sim.wait(timeout=120) == 0, procs.log("sim")[-3000:]
    log = procs.log("sim")
    assert log.count("misc-sim: ignored a report put on") == 1, log[-3000:]
    rep = json.loads(report.read_text())
    assert rep["complete"] and rep["map"] == "tee1" and rep["ticks"] > 5
    ros = Ros("jazzy")
    with Reader(mcap) as r:
        cov = [ros.deserialize(d, c.msgtype) for c, _, d in r.messages() if c.topic == "/misc/coverage"]
    assert np.asarray(cov[-1].data)[0] == 1.0, cov[-1].data  # the view stayed to the end of the run


def test_render_config_names_its_templates_and_explains_its_options(tmp_path):
    # before: "render-config: [Errno 2] No such file or directory: '.../deploy/zenoh/nosuch.json5'", and -o,
    # --keep-comments and the template argument had no help (--credentials named USER, the login's name)
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "deploy" / "render-config.py"
    p = subprocess.run([sys.executable, str(script), "nosuch"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.strip().splitlines() == [
        "render-config: no template 'nosuch': give one of robot, robot-mtls, robot-tls, robot-userpass, router, "
        "router-mtls-acl, router-tls, router-userpass-acl, or a .json5 path"], p.stderr
    h = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=60)
    opts = _options(h.stdout)
    assert all(opts[o] for o in ("--output", "--credentials", "--keep-comments")), opts
    assert "USER_NAME" in opts["--credentials"]


def test_ctl_add_with_an_agent_log_it_cannot_write_is_refused_before_the_world_reserves(system, procs, tmp_path):
    # before: the world reserved robot 3's cell, then misc-ctl died with a NotADirectoryError traceback
    # (status 1) and started no agent: the reservation ended as add-never-joined
    (tmp_path / "file").write_text("x")
    s = system("tee1", robots=1)
    s.start_store()
    s.connect()
    s.start_world()
    p = procs.start("add", module_cmd(CTL, "--connect", s.ep, "--run", s.run, "add", "3", "--agent-log",
                                      str(tmp_path / "file" / "agent.log")))
    assert p.wait(timeout=30) == 2, procs.log("add")[-2000:]
    lines = procs.log("add").strip().splitlines()
    assert lines == [f"misc-ctl: error: cannot write --agent-log {tmp_path / 'file' / 'agent.log'}: "
                     f"{tmp_path / 'file'} is not a directory (see --help)"], lines
    assert "3" not in s.ctl("status")["robots"]


def test_misc_bench_help_says_what_every_subcommand_measures_and_no_subcommand_is_one_line(procs):
    # before: --help printed the module docstring (``literal`` marks, 'distributed, viewer: delegated to
    # misc_world.bench.distributed.main(argv)'), and no subcommand printed it all with status 2
    from misc_world.bench.main import COMMANDS

    text = _help(procs, "bench-help", BENCH)
    assert text.startswith("usage: misc-bench SUBCOMMAND") and "``" not in text and "delegated" not in text, text
    for sub in COMMANDS:
        assert re.search(rf"^- {sub}\b", text, re.M), sub
    p = procs.start("bench-none", module_cmd(BENCH))
    assert p.wait(timeout=30) == 2
    lines = procs.log("bench-none").strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("misc-bench: give a subcommand: algorithm, "), lines[:3]
