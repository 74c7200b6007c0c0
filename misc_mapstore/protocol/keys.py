"""The Zenoh key space of a run.  Everything of run ``R`` lives under ``misc/R/`` (docs/protocol.md).

| key | who writes | what |
|---|---|---|
| ``misc/R/robot/<id>`` | agent | liveliness token of robot ``id`` |
| ``misc/R/robot/<id>/delta`` | agent | its map deltas (``misc-delta/1``) |
| ``misc/R/robot/<id>/action`` | agent | its action for a tick (``misc-action/1``) |
| ``misc/R/robot/<id>/spawn`` | world (queryable) | body request for robot ``id`` (``misc-spawn/1``) |
| ``misc/R/robot/<id>/obs`` | world | the robot's observation (``misc-obs/1``) |
| ``misc/R/robot/<id>/gates`` | agent | its private GATE cells, for the viewer |
| ``misc/R/map`` | store (put + queryable) | the map as JSON (``misc-map/1``); binary on request |
| ``misc/R/map/sync`` | store (queryable) | snapshot and missing deltas (``misc-sync-reply/1``) |
| ``misc/R/store`` | store | liveliness token of the store |
| ``misc/R/world`` | world | liveliness token of the world |
| ``misc/R/tick`` | world | the clock (``misc-tick/1``) |
| ``misc/R/progress`` | world | progress (JSON ``misc-progress/1``), at least once a second; queryable |
| ``misc/R/report`` | world | the report, JSON ``misc-report/1`` (a get during the run: so far) |
| ``misc/R/ctl`` | world (queryable) | status / kill / add (``misc-control/1``) |
"""

from __future__ import annotations

import re

RUN_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
RUN_ID_RULE = "letters, digits, '_', '.', '-' (at most 64)"  # RUN_ID_RE, said to the user


def valid_run_id(run: str) -> bool:
    return isinstance(run, str) and RUN_ID_RE.match(run) is not None


class Keys:
    """Key expressions for one run id."""

    def __init__(self, run: str) -> None:
        if not valid_run_id(run):
            raise ValueError(f"bad run id {run!r}: {RUN_ID_RULE}")
        self.run = run
        self.root = f"misc/{run}"

    def robot_token(self, robot: str) -> str:
        return f"{self.root}/robot/{robot}"

    @property
    def robot_tokens(self) -> str:
        return f"{self.root}/robot/*"

    def delta(self, robot: str) -> str:
        return f"{self.root}/robot/{robot}/delta"

    def action(self, robot: str) -> str:
        return f"{self.root}/robot/{robot}/action"

    def spawn(self, robot: str) -> str:
        return f"{self.root}/robot/{robot}/spawn"

    def obs(self, robot: str) -> str:
        return f"{self.root}/robot/{robot}/obs"

    def gates(self, robot: str) -> str:
        return f"{self.root}/robot/{robot}/gates"

    def robot_key(self, robot: str, leaf: str) -> str:
        return f"{self.root}/robot/{robot}/{leaf}"

    def all_robots(self, leaf: str) -> str:
        """Wildcard over every robot's ``leaf`` key (e.g. ``delta``)."""
        return f"{self.root}/robot/*/{leaf}"

    @property
    def map(self) -> str:
        return f"{self.root}/map"

    @property
    def sync(self) -> str:
        return f"{self.root}/map/sync"

    @property
    def store_token(self) -> str:
        return f"{self.root}/store"

    @property
    def world_token(self) -> str:
        return f"{self.root}/world"

    @property
    def tick(self) -> str:
        return f"{self.root}/tick"

    @property
    def progress(self) -> str:
        return f"{self.root}/progress"

    @property
    def report(self) -> str:
        return f"{self.root}/report"

    @property
    def ctl(self) -> str:
        return f"{self.root}/ctl"

    @property
    def everything(self) -> str:
        return f"{self.root}/**"

    def robot_of(self, key: str) -> str | None:
        """The robot id in ``misc/R/robot/<id>[/...]``, or None."""
        prefix = f"{self.root}/robot/"
        if not key.startswith(prefix):
            return None
        rest = key[len(prefix):]
        return rest.split("/", 1)[0] or None
