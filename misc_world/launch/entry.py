"""The console scripts' entry points (``[project.scripts]`` in pyproject.toml).

Each one imports its program's module only when called: a cold start spends most of a second importing
numpy, zenoh, pymunk and rerun, and a Ctrl-C in that moment raised KeyboardInterrupt out of the import,
before any of the program's own handlers, and printed a traceback.  Here it ends the command with one
line and status 1, as a Ctrl-C while a program loads its plan does.  This module imports nothing of
weight itself.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

PROGRAMS = {  # console script -> the module whose main(argv) it runs
    "misc-sim": "misc_world.launch.sim",
    "misc-world": "misc_world.node.cli",
    "misc-agent": "misc_agent.agent",
    "misc-mapstore": "misc_world.launch.mapstore",
    "misc-ctl": "misc_world.launch.ctl",
    "misc-bench": "misc_world.bench.main",
    "misc-ros2": "misc_world.ros2.node",
}


def launch(program: str, argv: Sequence[str] | None = None) -> int:
    """Import ``program``'s module and run its ``main(argv)``; a Ctrl-C before the program's own handlers
    (in the imports) is one line on stderr and status 1."""
    try:
        module = importlib.import_module(PROGRAMS[program])
        return module.main(None if argv is None else list(argv))
    except KeyboardInterrupt:
        print(f"{program}: interrupted while starting", file=sys.stderr)
        return 1


def misc_sim(argv: Sequence[str] | None = None) -> int:
    return launch("misc-sim", argv)


def misc_world(argv: Sequence[str] | None = None) -> int:
    return launch("misc-world", argv)


def misc_agent(argv: Sequence[str] | None = None) -> int:
    return launch("misc-agent", argv)


def misc_mapstore(argv: Sequence[str] | None = None) -> int:
    return launch("misc-mapstore", argv)


def misc_ctl(argv: Sequence[str] | None = None) -> int:
    return launch("misc-ctl", argv)


def misc_bench(argv: Sequence[str] | None = None) -> int:
    return launch("misc-bench", argv)


def misc_ros2(argv: Sequence[str] | None = None) -> int:
    return launch("misc-ros2", argv)
