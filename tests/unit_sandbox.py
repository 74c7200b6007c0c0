"""Run the deploy/systemd units without systemd, as far as that can be done (tests only).

The pure half reads a unit file (``[Service]`` settings, continuation lines, ``EnvironmentFile=``,
``Environment=``) and builds the ``ExecStart`` argv the way systemd does: ``%i`` is the instance,
``${VAR}`` is replaced inside a word, a word that is only ``$VAR`` becomes that variable's
whitespace-separated words (none when unset).  The environment is systemd's clean one (``PATH``,
``HOME`` / ``USER`` / ``LOGNAME`` / ``SHELL`` of ``User=``, ``STATE_DIRECTORY``) plus the files and
``Environment=`` lines, in order.

The other half, :func:`main`, runs inside ``unshare --mount --net`` as root (see
tests/process/test_deploy_units.py): it follows deploy/README.md's "Running on several machines" on one host
(install under /opt/misc, certificates, configs, /etc/misc/misc.env) and then starts every unit's
``ExecStart`` as the unit's ``User=``/``Group=`` with its environment, ``WorkingDirectory=``,
``NoNewPrivileges=yes`` and, for ``ProtectHome=yes``, /home, /root and /run/user hidden by empty
read-only mounts; ``PrivateTmp=yes`` is an empty /tmp; ``ProtectSystem=strict`` is approximated by
read-only /opt/misc and /etc/misc (the unit may write only its ``StateDirectory``, /var/lib/misc).
It prints one JSON object with what it saw.
"""

from __future__ import annotations

import ctypes
import json
import os
import pwd
import re
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

SYSTEMD_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
_VAR_WORD = re.compile(r"^\$([A-Za-z_][A-Za-z0-9_]*)$")
_VAR_BRACED = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")


@dataclass
class Unit:
    name: str
    sections: dict[str, list[tuple[str, str]]] = field(default_factory=dict)

    def get(self, key: str, section: str = "Service") -> list[str]:
        return [v for k, v in self.sections.get(section, []) if k == key]

    def one(self, key: str, default: str | None = None, section: str = "Service") -> str | None:
        vals = self.get(key, section)
        return vals[-1] if vals else default


def parse_unit(text: str, name: str = "") -> Unit:
    """The settings of a unit file, in order (``\\`` continuation lines joined)."""
    unit = Unit(name)
    section = ""
    pending = ""
    for raw in text.splitlines():
        line = pending + raw.strip() if pending else raw.strip()
        pending = ""
        if line.endswith("\\"):
            pending = line[:-1] + " "
            continue
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
            unit.sections.setdefault(section, [])
            continue
        key, sep, value = line.partition("=")
        if sep:
            unit.sections.setdefault(section, []).append((key.strip(), value.strip()))
    return unit


def specifiers(text: str, instance: str) -> str:
    return text.replace("%%", "\0").replace("%i", instance).replace("%I", instance).replace("\0", "%")


def parse_env_file(text: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        key, sep, value = line.partition("=")
        if not sep:
            continue
        value = value.strip()
        if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
            value = value[1:-1]
        out[key.strip()] = value
    return out


def unit_environment(unit: Unit, instance: str, read=lambda p: Path(p).read_text()) -> dict[str, str]:
    """systemd's environment of the service: the clean base, then EnvironmentFile= and Environment=."""
    user = unit.one("User", "root") or "root"
    try:
        pw = pwd.getpwnam(user)
        home, shell = pw.pw_dir, pw.pw_shell
    except KeyError:
        home, shell = "/", "/bin/sh"
    env = {"PATH": SYSTEMD_PATH, "LANG": "C.UTF-8", "USER": user, "LOGNAME": user, "HOME": home, "SHELL": shell}
    state = unit.one("StateDirectory")
    if state:
        env["STATE_DIRECTORY"] = f"/var/lib/{state}"
    for k, v in unit.sections.get("Service", []):
        if k == "EnvironmentFile":
            path = specifiers(v, instance)
            optional = path.startswith("-")
            path = path.lstrip("-")
            try:
                env.update(parse_env_file(read(path)))
            except FileNotFoundError:
                if not optional:
                    raise
        elif k == "Environment":
            for word in shlex.split(specifiers(v, instance)):
                key, sep, value = word.partition("=")
                if sep:
                    env[key] = value
    return env


def exec_argv(unit: Unit, instance: str, env: dict[str, str]) -> list[str]:
    """The ``ExecStart`` argv with specifiers and variables expanded as systemd does."""
    cmd = unit.one("ExecStart")
    if not cmd:
        raise ValueError(f"{unit.name}: no ExecStart")
    cmd = specifiers(cmd, instance).lstrip("-@+!:")
    out: list[str] = []
    for word in shlex.split(cmd):
        m = _VAR_WORD.match(word)
        if m:
            out.extend(env.get(m.group(1), "").split())
        else:
            out.append(_VAR_BRACED.sub(lambda mm: env.get(mm.group(1), ""), word))
    return out


# ------------------------------------------------------------------------ inside the namespace

PR_SET_NO_NEW_PRIVS = 38


def _no_new_privs() -> None:
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0)


def sh(argv: list[str], **kw) -> subprocess.CompletedProcess:
    kw.setdefault("capture_output", True)
    kw.setdefault("text", True)
    kw.setdefault("timeout", 300)
    return subprocess.run(argv, **kw)


def must(argv: list[str], **kw) -> subprocess.CompletedProcess:
    p = sh(argv, **kw)
    if p.returncode != 0:
        raise SystemExit(f"unit_sandbox: {' '.join(argv)} exited {p.returncode}: {p.stdout[-2000:]} {p.stderr[-2000:]}")
    return p


class Services:
    def __init__(self, units_dir: Path, logs: Path) -> None:
        self.units_dir, self.logs = units_dir, logs
        self.procs: dict[str, subprocess.Popen] = {}
        self.seen: dict[str, dict] = {}

    def start(self, unit_file: str, instance: str = "") -> subprocess.Popen:
        unit = parse_unit((self.units_dir / unit_file).read_text(), unit_file)
        env = unit_environment(unit, instance)
        argv = exec_argv(unit, instance, env)
        user, group = unit.one("User", "root"), unit.one("Group")
        nnp = unit.one("NoNewPrivileges") == "yes"
        name = unit_file.replace("@.service", f"@{instance}").replace(".service", "")
        log = open(self.logs / f"{name}.log", "w")  # noqa: SIM115 - closed by the child's exit
        p = subprocess.Popen(argv, env=env, cwd=unit.one("WorkingDirectory", "/"), user=user, group=group,
                             extra_groups=[], stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                             preexec_fn=_no_new_privs if nnp else None, start_new_session=True)
        self.procs[name] = p
        self.seen[name] = {"argv": argv, "user": user, "env": {k: env[k] for k in sorted(env)}}
        return p

    def log(self, name: str) -> str:
        p = self.logs / f"{name}.log"
        return p.read_text(errors="replace") if p.exists() else ""

    def wait_log(self, name: str, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in self.log(name):
                return True
            if self.procs[name].poll() is not None:
                return text in self.log(name)
            time.sleep(0.1)
        return False

    def uid_of(self, name: str) -> int | None:
        try:
            for line in Path(f"/proc/{self.procs[name].pid}/status").read_text().splitlines():
                if line.startswith("Uid:"):
                    return int(line.split()[1])
        except OSError:
            return None
        return None

    def stop_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                os.killpg(p.pid, 15)
        for p in self.procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, 9)
                p.wait(timeout=10)


def query_child() -> str:
    """deploy/multihost.py's QUERY_CHILD (``CONF KEY TIMEOUT``: asks KEY until a JSON reply, prints
    ``{"reply": ...}``), from the installed copy under /opt/misc."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("misc_deploy_multihost", "/opt/misc/deploy/multihost.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod.QUERY_CHILD


def as_misc(argv: list[str], **kw) -> list[str]:
    """``sudo -u misc`` without sudo: setpriv to the misc user and its groups, clean environment."""
    return ["setpriv", "--reuid=misc", "--regid=misc", "--init-groups", "--", "env", "-i", f"PATH={SYSTEMD_PATH}",
            "HOME=/var/lib/misc", *argv]


def main(cfg_path: str) -> int:
    cfg = json.loads(Path(cfg_path).read_text())
    out: dict = {}
    must(["ip", "link", "set", "lo", "up"])
    # /opt/misc, /etc/misc, /var/lib/misc of this namespace are directories of the test (on disk); the
    # test's directory itself is seen at /opt/work (its /tmp is hidden below, as PrivateTmp does)
    must(["mount", "-t", "tmpfs", "tmpfs", "/opt"])
    os.mkdir("/opt/misc")
    os.mkdir("/opt/work")
    must(["mount", "--bind", cfg["work"], "/opt/work"])
    work = Path("/opt/work")
    logs = work / "logs"
    logs.mkdir(exist_ok=True)
    must(["mount", "--bind", str(work / "opt-misc"), "/opt/misc"])
    must(["mount", "--bind", str(work / "etc-misc"), "/etc/misc"])
    must(["mount", "--bind", str(work / "var-lib-misc"), "/var/lib/misc"])
    # -- deploy/README.md step 1 (the clone is the test's copy of the working tree)
    env = {"HOME": "/root", "PATH": f"{SYSTEMD_PATH}", "UV_OFFLINE": "1"}
    t0 = time.monotonic()
    p = sh(["env", "UV_PYTHON_INSTALL_DIR=/opt/misc/python", cfg["uv"], *cfg["uv_sync_args"]], cwd="/opt/misc", env=env)
    out["install"] = {"rc": p.returncode, "seconds": round(time.monotonic() - t0, 1), "err": p.stderr[-1500:]}
    if p.returncode != 0:
        print(json.dumps(out))
        return 1
    out["interpreter"] = os.path.realpath("/opt/misc/.venv/bin/python")
    os.makedirs("/etc/misc", exist_ok=True)
    shutil.copy("/opt/misc/deploy/systemd/misc.env", "/etc/misc/misc.env")
    text = Path("/etc/misc/misc.env").read_text()
    for k, v in cfg["misc_env"].items():
        text, n = re.subn(rf"^{k}=.*$", f"{k}={v}", text, flags=re.M)
        if n != 1:
            raise SystemExit(f"unit_sandbox: misc.env has no single {k}= line")
    Path("/etc/misc/misc.env").write_text(text)
    # -- step 2 and 3: certificates and configs, as the guide gives them
    for cmd in cfg["setup"]:
        must(["bash", "-c", cmd], cwd="/opt/misc", env={**env, "PATH": SYSTEMD_PATH})
    # -- systemd-analyze verify (the binaries exist now)
    vdir = work / "verify"
    vdir.mkdir(exist_ok=True)
    names = []
    for u in ("misc-mapstore.service", "misc-world.service", "misc-agent@.service"):
        dst = u.replace("@.service", "@1.service")
        shutil.copy(f"/opt/misc/deploy/systemd/{u}", vdir / dst)
        names.append(str(vdir / dst))
    if shutil.which("systemd-analyze"):
        v = sh(["systemd-analyze", "verify", "--man=no", *names], timeout=120)
        out["verify"] = {"rc": v.returncode, "output": (v.stdout + v.stderr)[-3000:]}
    else:
        out["verify"] = None
    # -- the sandbox: homes hidden, private /tmp, install and configs read-only
    for d in ("/home", "/root", "/run/user"):
        if os.path.isdir(d):
            must(["mount", "-t", "tmpfs", "-o", "ro,mode=0755", "tmpfs", d])
    must(["mount", "-t", "tmpfs", "tmpfs", "/tmp"])
    for d in ("/opt/misc", "/etc/misc"):
        must(["mount", "-o", "remount,bind,ro", d])
    out["home_hidden"] = not any(Path("/root").iterdir())
    # the control: an interpreter that lives under a home (the test's own environment) cannot start
    ctrl = sh(as_misc([cfg["home_tool"], "--help"]), timeout=60)
    out["home_tool"] = {"rc": ctrl.returncode, "err": (ctrl.stdout + ctrl.stderr)[-500:]}
    svc = Services(Path("/opt/misc/deploy/systemd"), logs)
    try:
        svc.start("misc-mapstore.service")
        out["store_ready"] = svc.wait_log("misc-mapstore", "ready", 60)
        svc.start("misc-world.service")
        time.sleep(1.0)
        ctl = sh(as_misc(["bash", "-c", cfg["status_cmd"]]), timeout=60)
        out["status_before"] = {"rc": ctl.returncode, "out": ctl.stdout, "err": ctl.stderr[-1000:]}
        asking = subprocess.Popen(as_misc(["/opt/misc/.venv/bin/python", "-c", query_child(), "/etc/misc/ctl.json5",
                                           f"misc/{cfg['misc_env']['MISC_RUN']}/report", "150"]),
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for r in cfg["robots"]:
            svc.start("misc-agent@.service", r)
        out["uids"] = {n: svc.uid_of(n) for n in svc.procs}
        try:
            out["world_rc"] = svc.procs["misc-world"].wait(timeout=cfg["timeout"])
        except subprocess.TimeoutExpired:
            out["world_rc"] = None
        rq, rerr = asking.communicate(timeout=180)
        out["report_reply"] = json.loads(rq.strip().splitlines()[-1])["reply"] if rq.strip() else None
        out["report_reply_err"] = rerr[-1000:]
        agents = {}
        for r in cfg["robots"]:
            try:
                agents[r] = svc.procs[f"misc-agent@{r}"].wait(timeout=30)
            except subprocess.TimeoutExpired:
                agents[r] = None
        out["agents_rc"] = agents
        rep = Path(f"/var/lib/misc/report-{cfg['misc_env']['MISC_RUN']}.json")
        out["report_file"] = json.loads(rep.read_text()) if rep.exists() else None
        out["report_owner"] = pwd.getpwuid(rep.stat().st_uid).pw_name if rep.exists() else None
    finally:
        svc.stop_all()
        out["services"] = svc.seen
        out["logs"] = {n: svc.log(n)[-3000:] for n in svc.procs}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
