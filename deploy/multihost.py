#!/usr/bin/env python3
"""Run one MISC system across throw-away network namespaces: h0 holds misc-mapstore (with the router) and
misc-world, r1..rK one misc-agent each; they talk only over veth links through a bridge (deploy/netns.py).

    sudo deploy/multihost.sh [--map paper] [--robots 3] [--security none|mtls|userpass]
                             [--cut r1@20:5] [--report FILE] [--logs DIR] [--timeout 900]

``--cut HOST@AT:FOR`` unplugs HOST's link AT seconds after the world started, for FOR seconds (repeatable).
Exit status: the world's (0 = coverage complete), 77 when namespaces cannot be made here, 2 on bad input.
Everything (namespaces, links, processes) is removed at the end, also on error or Ctrl-C.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
PORT = 7447


def _load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


netns = _load("misc_deploy_netns", HERE / "netns.py")
rc = _load("misc_render_config", HERE / "render-config.py")


@dataclass(frozen=True)
class Cut:
    host: str
    at: float
    duration: float


def parse_cut(text: str) -> Cut:
    try:
        host, rest = text.split("@", 1)
        at, dur = rest.split(":", 1)
        return Cut(host, float(at), float(dur))
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad --cut {text!r}: expected HOST@AT:FOR, e.g. r1@20:5") from None


def tool(name: str) -> str:
    """The console script ``name`` of this environment (next to the running python), else on PATH."""
    p = Path(sys.executable).parent / name
    if p.exists():
        return str(p)
    found = shutil.which(name)
    if found is None:
        raise SystemExit(f"multihost: {name} not found (run through 'uv run' in the project)")
    return found


def world_takes_zenoh_config() -> bool:
    p = subprocess.run([tool("misc-world"), "run", "--help"], capture_output=True, text=True, timeout=60)
    return "--zenoh-config" in p.stdout


def render(template: str, out: Path, **values: str) -> str:
    out.write_text(rc.render(rc.template_path(template).read_text(), values))
    return str(out)


def configs(security: str, work: Path, h0: str, robots: list[str]) -> tuple[str, dict[str, str]]:
    """(router endpoint as robots see it, {identity: config file}) for ``security``."""
    scheme = "tcp" if security in ("none", "userpass") else "tls"
    ep = f"{scheme}/{h0}:{PORT}"
    local = f"{scheme}/127.0.0.1:{PORT}"
    files: dict[str, str] = {}
    listen = f"{scheme}/0.0.0.0:{PORT}"
    if security == "none":
        files["store"] = render("router", work / "router.json5", LISTEN=listen)
        files["world"] = render("robot", work / "world.json5", ROUTER=local)
        for r in robots:
            files[r] = render("robot", work / f"robot-{r}.json5", ROUTER=ep)
        return ep, files
    certs = work / "certs"
    if security == "mtls":
        subprocess.run([str(HERE / "make-certs.sh"), "-o", str(certs), "-s", f"IP:{h0}", *robots], check=True,
                       capture_output=True, timeout=120)
        files["store"] = render("router-mtls-acl", work / "router.json5", LISTEN=listen, ROBOTS=",".join(robots),
                                CERT_DIR=str(certs))
        files["world"] = render("robot-mtls", work / "world.json5", ROUTER=local, IDENTITY="world",
                                CERT_DIR=str(certs))
        for r in robots:
            files[r] = render("robot-mtls", work / f"robot-{r}.json5", ROUTER=ep, ROBOT=r, CERT_DIR=str(certs))
        return ep, files
    creds = work / "credentials.txt"
    subprocess.run([str(HERE / "make-credentials.sh"), "-o", str(creds), *robots], check=True,
                   capture_output=True, timeout=60)
    files["store"] = render("router-userpass-acl", work / "router.json5", LISTEN=listen, ROBOTS=",".join(robots),
                            CREDENTIALS=str(creds))
    files["world"] = render("robot-userpass", work / "world.json5", ROUTER=local, USER_NAME="world",
                            PASSWORD=rc.password_of(creds, "world"))
    for r in robots:
        files[r] = render("robot-userpass", work / f"robot-{r}.json5", ROUTER=ep, ROBOT=r,
                          PASSWORD=rc.password_of(creds, f"robot-{r}"))
    return ep, files


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map", default="paper")
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--run", default="multihost")
    ap.add_argument("--security", choices=("none", "mtls", "userpass"), default="mtls")
    ap.add_argument("--cut", type=parse_cut, action="append", default=[], metavar="HOST@AT:FOR")
    ap.add_argument("--report", type=Path, default=None, help="copy the world's report here")
    ap.add_argument("--logs", type=Path, default=None, help="keep the processes' logs here")
    ap.add_argument("--timeout", type=float, default=900.0, help="give up after this many seconds")
    ap.add_argument("--world-args", default="", help="extra misc-world run arguments (one string)")
    args = ap.parse_args(argv)
    if not 1 <= args.robots <= 200:
        ap.error("--robots must be 1..200")
    reason = netns.unavailable_reason()
    if reason is not None:
        print(f"multihost: cannot make network namespaces here: {reason}", file=sys.stderr)
        return 77
    robots = [str(i) for i in range(1, args.robots + 1)]
    hosts = ["h0", *(f"r{r}" for r in robots)]
    for c in args.cut:
        if c.host not in hosts:
            ap.error(f"--cut {c.host}: no such host (have {', '.join(hosts)})")
    work = Path(tempfile.mkdtemp(prefix="misc-multihost-"))
    logs = args.logs or work / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    status = 1
    with netns.topology(hosts) as net:
        ep, files = configs(args.security, work, net.addr("h0"), robots)
        print(f"multihost: hosts {', '.join(f'{h}={net.addr(h)}' for h in hosts)}; router {ep}; "
              f"security {args.security}; logs {logs}", flush=True)

        def start(host: str, name: str, argv: list[str]) -> subprocess.Popen:
            log = open(logs / f"{name}.log", "w")  # noqa: SIM115 - closed with the process
            return net.popen(host, argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

        report = work / "report.json"
        world_zenoh = ["--mode", "client", "--zenoh-config", files["world"]]
        if not world_takes_zenoh_config():
            if args.security != "none":
                raise SystemExit("multihost: this misc-world run has no --zenoh-config: only --security none works")
            world_zenoh = []
        store = start("h0", "misc-mapstore", [
            tool("misc-mapstore"), "--mode", "router", "--listen", f"{ep.split('/')[0]}/0.0.0.0:{PORT}",
            "--zenoh-config", files["store"], "--run", args.run, "--map", args.map,
            "--data-dir", str(work / "store")])
        world = start("h0", "misc-world", [
            tool("misc-world"), "run", "--map", args.map, "--robots", str(args.robots), "--run", args.run,
            "--connect", f"{ep.split('/')[0]}/127.0.0.1:{PORT}", *world_zenoh,
            "--report", str(report), *args.world_args.split()])
        started = time.monotonic()
        agents = {r: start(f"r{r}", f"misc-agent-{r}", [
            tool("misc-agent"), "--robot", r, "--run", args.run, "--mode", "client", "--connect", ep,
            "--zenoh-config", files[r]]) for r in robots}

        def cutter(c: Cut) -> None:
            time.sleep(max(0.0, started + c.at - time.monotonic()))
            if world.poll() is None:
                print(f"multihost: cut {c.host} for {c.duration:g} s", flush=True)
                net.cut(c.host)
                time.sleep(c.duration)
                net.restore(c.host)
                print(f"multihost: restored {c.host}", flush=True)

        threads = [threading.Thread(target=cutter, args=(c,), daemon=True) for c in args.cut]
        for t in threads:
            t.start()
        try:
            status = world.wait(timeout=args.timeout)
        except subprocess.TimeoutExpired:
            print(f"multihost: the world did not finish within {args.timeout:g} s", file=sys.stderr)
            status = 1
        except KeyboardInterrupt:
            status = 130
        for p in (*agents.values(), world, store):
            net.stop(p)
        if report.exists():
            rep = json.loads(report.read_text())
            print(f"multihost: complete={rep.get('complete')} covered={rep.get('covered_cells')}/"
                  f"{rep.get('coverable_cells')} makespan={rep.get('makespan_ticks')} "
                  f"repetition={rep.get('repetition_rate')}", flush=True)
            if args.report:
                shutil.copyfile(report, args.report)
        else:
            print(f"multihost: no report; see {logs}", file=sys.stderr)
    if args.logs is not None or status == 0:
        shutil.rmtree(work, ignore_errors=True)  # certificates, configs, store data (logs are in --logs)
    else:
        print(f"multihost: kept {work} for a look", file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
