"""What every benchmark shares: the console, the header with the code version and the machine
(:func:`provenance`), tables followed by the command that made them, number formats, option lists and
an argument parser that raises :class:`BenchError` (exit status 2) instead of exiting.

Imported by the benchmark modules of this package; it imports none of them.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import os
import platform
import shlex
import shutil
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console
from rich.table import Table

POLICIES = ("rejoin", "paper")


def auto_max_ticks(free_cells: int, rows: int, cols: int) -> int:
    """The tick bound of one benchmark run: generous (10 x the cells), never unbounded."""
    return 10 * free_cells + 4 * (rows + cols) + 500


class BenchError(Exception):
    """Bad options (exit status 2)."""


# -- output --------------------------------------------------------------------------------------


def make_console() -> Console:
    out = sys.stdout
    width = shutil.get_terminal_size((160, 24)).columns if out.isatty() else 160
    return Console(file=out, width=max(width, 100), highlight=False, soft_wrap=False)


def repo_root() -> Path:
    """The repository (where git is asked for the code version)."""
    return Path(__file__).resolve().parents[2]


def provenance() -> dict:
    """What was measured and where: code version, planner hash, machine and its load."""
    info: dict = {"python": platform.python_version(), "cpus": os.cpu_count()}
    with contextlib.suppress(OSError):
        info["load"] = [round(x, 2) for x in os.getloadavg()]
    try:
        import misc_agent.planner as planner_mod

        digest = hashlib.sha1()
        for part in sorted(Path(planner_mod.__file__).parent.glob("*.py")):  # the planner package
            digest.update(part.name.encode() + b"\0" + part.read_bytes())
        info["planner_sha1"] = digest.hexdigest()[:10]
    except Exception:  # noqa: BLE001 - the hash is informative only
        pass
    try:
        root = str(repo_root())
        rev = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        if rev.returncode == 0:
            info["git"] = rev.stdout.strip()
            st = subprocess.run(["git", "-C", root, "status", "--porcelain", "--", "misc_agent", "misc_world",
                                 "misc_mapstore"], capture_output=True, text=True, timeout=5)
            if st.returncode == 0 and st.stdout.strip():
                info["git"] += f"+{len(st.stdout.strip().splitlines())} modified"
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def command_line(sub: str, rest: Sequence[str]) -> str:
    return "misc-bench " + shlex.join([sub, *rest])


def header(console: Console, command: str) -> dict:
    prov = provenance()
    console.print(f"[bold]$ {command}[/bold]")
    parts = [f"git {prov['git']}" if "git" in prov else None,
             f"planner {prov['planner_sha1']}" if "planner_sha1" in prov else None,
             f"python {prov['python']}", f"{prov['cpus']} cpus",
             f"load {' '.join(map(str, prov['load']))}" if "load" in prov else None,
             time.strftime("%Y-%m-%d %H:%M:%S")]
    console.print("  " + ", ".join(p for p in parts if p), style="dim")
    return prov


def show_table(console: Console, table: Table, command: str, note: str = "") -> None:
    """A table, then the command line that produced its figures (and a note)."""
    console.print(table)
    console.print(f"  from: {command}" + (f"  ({note})" if note else ""), style="dim")


def fmt_pct(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{100 * x:.{digits}f}%"


def fmt_num(x: float | None, digits: int = 0) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return ">cap"
    return f"{x:,.{digits}f}" if digits else f"{round(x):,}"


def median(values: Sequence[float]) -> float:
    return float(statistics.median(values))


def write_json(path: str | None, payload: dict) -> None:
    if path:
        with open(path, "w") as f:
            json.dump(payload, f, indent=1, default=str)
            f.write("\n")


# -- parsing helpers -----------------------------------------------------------------------------


def int_list(text: str, what: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise BenchError(f"{what}: expected comma-separated integers, got {text!r}") from None
    if not out or any(x < 1 for x in out):
        raise BenchError(f"{what}: expected positive integers, got {text!r}")
    return out


def map_list(text: str | None) -> list[str]:
    from misc_world.floorplan import builtin_names

    names = list(builtin_names())
    if not text or text == "all":
        return names
    out = [x.strip() for x in text.split(",") if x.strip()]
    bad = [m for m in out if m not in names]
    if bad:
        raise BenchError(f"--maps: unknown built-in map(s) {', '.join(bad)} (built-ins: {', '.join(names)})")
    return out


def policy_list(text: str) -> list[str]:
    out = [x.strip() for x in text.split(",") if x.strip()]
    bad = [p for p in out if p not in POLICIES]
    if bad or not out:
        raise BenchError(f"--policies: unknown policy {', '.join(bad) or text!r} (use {', '.join(POLICIES)})")
    return out


def error_line(sub: str, e: Exception) -> str:
    """The one stderr line of a bad-input error of ``misc-bench SUB``: named by the program and subcommand
    (BenchError and MapError messages that name neither get ``misc-bench SUB: `` first)."""
    message = str(e)
    return message if message.startswith("misc-bench") else f"misc-bench {sub}: {message}"


class Parser(argparse.ArgumentParser):
    def error(self, message: str):  # raise instead of exiting, so main() returns the status
        raise BenchError(f"{self.prog}: {message}")


def trim_pstats(text: str) -> str:
    """pstats output without its leading blank lines and with the repository prefix shortened."""
    root = str(repo_root()) + os.sep
    lines = [ln.replace(root, "") for ln in text.splitlines()]
    while lines and not lines[0].strip():
        lines.pop(0)
    return "\n".join(lines).rstrip()
