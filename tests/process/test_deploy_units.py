"""The systemd units of deploy/systemd and the guide of deploy/README.md, without systemd.

These machines have no systemd running, so tests/unit_sandbox.py does what the units say, as far as
that can be done by hand: inside a mount and network namespace of its own (root), it follows the
guide's commands on one host (they are read from deploy/README.md: the install under /opt/misc, the
certificates, the rendered configs, ownership), checks the unit files with ``systemd-analyze verify``
(installed here with the ``systemd`` package), then starts each unit's ``ExecStart`` as the unit's
``User=`` with its environment, home directories hidden (``ProtectHome=yes``), a private /tmp,
/opt/misc and /etc/misc read-only: store, world and three robots with mutual TLS and access control.
The operator's ``misc-ctl status`` (run as ``misc``, as the guide says) and the world's report (a query
as the ``ctl`` identity, and the report file) work.  Needs root (skipped otherwise).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT
from unit_sandbox import exec_argv, parse_env_file, parse_unit, unit_environment

UNITS = ROOT / "deploy" / "systemd"
GUIDE = ROOT / "deploy" / "README.md"
ROBOTS = ["1", "2", "3"]


def test_unit_argv_and_environment_as_systemd_builds_them():
    unit = parse_unit((UNITS / "misc-agent@.service").read_text(), "misc-agent@.service")
    files = {"/etc/misc/misc.env": (UNITS / "misc.env").read_text(),
             "/etc/misc/agent-2.env": "MISC_AGENT_ARGS=--start 33,1 --policy paper\n"}

    def read(p: str) -> str:
        if p not in files:
            raise FileNotFoundError(p)
        return files[p]

    env = unit_environment(unit, "2", read)
    assert env["MISC_RUN"] == "run1" and env["PATH"].startswith("/usr/local/sbin")
    argv = exec_argv(unit, "2", env)
    assert argv[:3] == ["/opt/misc/.venv/bin/misc-agent", "--robot", "2"]
    assert "/etc/misc/robot-2.json5" in argv and argv[-4:] == ["--start", "33,1", "--policy", "paper"]
    assert argv[argv.index("--connect") + 1] == env["MISC_ROUTER"]
    del files["/etc/misc/agent-2.env"]  # EnvironmentFile=-... is optional: $MISC_AGENT_ARGS from misc.env
    argv = exec_argv(unit, "2", unit_environment(unit, "2", read))
    assert argv[-1] == "/etc/misc/robot-2.json5"
    assert parse_env_file("# c\nA='x y'\n B = 2\n") == {"A": "x y", "B": "2"}
    for name in ("misc-mapstore.service", "misc-world.service", "misc-agent@.service"):
        u = parse_unit((UNITS / name).read_text(), name)
        assert u.one("User") == "misc" and u.one("ProtectHome") == "yes", name
        assert u.one("ExecStart").startswith("/opt/misc/.venv/bin/"), name


def guide_commands() -> dict:
    """The commands of the guide's "Running on several machines", for one host (A = 127.0.0.1)."""
    text = GUIDE.read_text()
    section = text[text.index("## Running on several machines"):]
    section = section[:section.index("**Watch it in Rerun.**")]
    lines = [ln.split("  #")[0].strip() for ln in section.splitlines()]
    out: dict = {"setup": []}
    sync = [ln for ln in lines if " uv sync " in ln]
    assert len(sync) == 1, sync
    m = re.fullmatch(r"sudo env UV_PYTHON_INSTALL_DIR=/opt/misc/python uv (sync .*)", sync[0])
    assert m, sync[0]
    out["uv_sync_args"] = m.group(1).split()
    for ln in lines:
        if ln.startswith("sudo deploy/make-certs.sh -o /etc/misc/certs -s"):
            out["setup"].append(ln.removeprefix("sudo ").replace("192.168.1.10", "127.0.0.1"))
        elif "deploy/render-config.py" in ln and ln.startswith("sudo .venv/bin/python"):
            cmd = ln.removeprefix("sudo ").replace("192.168.1.10", "127.0.0.1")
            if "ROBOT=1" in cmd:
                out["setup"] += [cmd.replace("ROBOT=1", f"ROBOT={r}").replace("robot-1.json5", f"robot-{r}.json5")
                                 for r in ROBOTS]
            else:
                out["setup"].append(cmd)
        elif ln.startswith("sudo -u misc /opt/misc/.venv/bin/misc-ctl") and ln.endswith(" status"):
            out["status_cmd"] = ln.removeprefix("sudo -u misc ")
    out["setup"].append("chown -R misc:misc /etc/misc && chmod 0600 /etc/misc/certs/*.key")
    assert "chown -R misc:misc /etc/misc && sudo chmod 0600 /etc/misc/certs/*.key" in section
    assert len(out["setup"]) == 1 + 3 + 3 + 1 and "status_cmd" in out, out
    return out


def test_guide_names_the_code_and_installs_uv_where_pip_is_externally_managed():
    text = GUIDE.read_text()
    assert "git clone <URL-of-this-repository> /opt/misc" in text
    assert "the repository you received this project from" in text
    assert "pipx install uv" in text and "externally-managed-environment" in text
    assert "example.invalid" not in text
    guide_commands()


@pytest.mark.slow
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root (a user, mount and network namespaces)")
def test_units_run_as_misc_with_homes_hidden_and_the_guide_works(tmp_path):
    # as root, .ci/run installs every one of them (util-linux, passwd, iproute2, openssl, uv on PATH): one
    # missing is a broken set-up, not a reason to pass over the test
    missing = [t for t in ("unshare", "setpriv", "useradd", "ip", "openssl", "uv") if not shutil.which(t)]
    assert not missing, f"missing tools {missing}: .ci/run installs them (apt-get: util-linux passwd iproute2 openssl)"
    cmds = guide_commands()
    made_user = subprocess.run(["getent", "passwd", "misc"], capture_output=True).returncode != 0
    made_dirs = [d for d in ("/etc/misc", "/var/lib/misc") if not os.path.exists(d)]
    if made_user:
        subprocess.run(["useradd", "--system", "--home", "/var/lib/misc", "--shell", "/usr/sbin/nologin", "misc"],
                       check=True, timeout=30)
    for d in made_dirs:
        os.mkdir(d)  # empty mount points; this namespace's content is bound over them
    try:
        work = tmp_path
        (work / "opt-misc").mkdir()
        files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True,
                               capture_output=True, timeout=60).stdout.split(b"\0")
        for f in files:
            if f and (ROOT / f.decode()).is_file():
                dst = work / "opt-misc" / f.decode()
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(ROOT / f.decode(), dst)
        (work / "etc-misc").mkdir()
        (work / "var-lib-misc").mkdir()
        shutil.chown(work / "var-lib-misc", "misc", "misc")  # StateDirectory=misc: owned by User=
        os.chmod(work, 0o755)
        uv_bin = _real_uv()
        cfg = {"work": str(work), "uv": uv_bin, "uv_sync_args": cmds["uv_sync_args"], "setup": cmds["setup"],
               "status_cmd": cmds["status_cmd"], "robots": ROBOTS, "timeout": 240,
               "home_tool": str(Path(sys.executable).parent / "misc-agent"),
               "misc_env": {"MISC_RUN": "run1", "MISC_MAP": "tee1", "MISC_ROBOTS": "3",
                            "MISC_ROUTER": "tls/127.0.0.1:7447"}}
        (work / "cfg.json").write_text(json.dumps(cfg))
        p = subprocess.run(["unshare", "--mount", "--net", "--propagation", "private", "--fork", "/usr/bin/python3",
                            str(ROOT / "tests" / "unit_sandbox.py"), str(work / "cfg.json")],
                           capture_output=True, text=True, timeout=900)
        assert p.returncode == 0 and p.stdout.strip(), p.stdout[-3000:] + p.stderr[-3000:]
        out = json.loads(p.stdout.strip().splitlines()[-1])
    finally:
        for d in made_dirs:
            os.rmdir(d)
        if made_user:
            subprocess.run(["userdel", "misc"], check=False, timeout=30)
    logs = json.dumps(out.get("logs", {}), indent=1)[-6000:]
    assert out["install"]["rc"] == 0, out["install"]
    assert not out["interpreter"].startswith(("/root/", "/home/")), out["interpreter"]
    if out["verify"] is not None:
        assert out["verify"]["rc"] == 0, out["verify"]["output"]
    assert out["home_hidden"]
    if os.path.realpath(sys.executable).startswith(("/root/", "/home/")):
        assert out["home_tool"]["rc"] != 0, out["home_tool"]  # the bug the guide avoids: a home interpreter
    assert out["store_ready"], logs
    st = json.loads(out["status_before"]["out"]) if out["status_before"]["rc"] == 0 else None
    assert st is not None and st["ok"] and st["run"] == "run1", (out["status_before"], logs)
    misc_uid = out["uids"]["misc-mapstore"]
    assert misc_uid not in (None, 0) and set(out["uids"].values()) == {misc_uid}, out["uids"]
    assert out["world_rc"] == 0, logs
    rep = out["report_file"]
    assert rep is not None and rep["complete"] and rep["map"] == "tee1" and out["report_owner"] == "misc"
    assert out["report_reply"] is not None and out["report_reply"]["schema"] == "misc-report/1", out
    assert out["agents_rc"] == dict.fromkeys(ROBOTS, 0), (out["agents_rc"], logs)
    agent = out["services"]["misc-agent@2"]
    assert agent["user"] == "misc" and agent["argv"][:3] == ["/opt/misc/.venv/bin/misc-agent", "--robot", "2"]
    print(f"install {out['install']['seconds']} s, interpreter {out['interpreter']}, "
          f"systemd-analyze verify: {'rc 0' if out['verify'] else 'not installed'}; "
          f"run complete: {rep['covered_cells']}/{rep['coverable_cells']} cells; status before the run: "
          f"coverage {st['coverage']}; the test's own home interpreter as misc: rc {out['home_tool']['rc']} "
          f"{out['home_tool']['err'].strip()[-160:]!r}")


def _real_uv() -> str:
    """The uv binary itself (a pyenv shim re-executes through pyenv, which lives in a home)."""
    found = os.path.realpath(shutil.which("uv") or "uv")
    if "/shims/" not in found:
        return found
    p = subprocess.run(["pyenv", "which", "uv"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip(), p.stderr
    return p.stdout.strip()
