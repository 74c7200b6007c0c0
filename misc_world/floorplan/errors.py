"""The one error every floor-plan loader raises for bad input."""

from __future__ import annotations


class MapError(Exception):
    """Bad map input, as one line ``FILE:ROW:COL: reason``.

    ``row`` and ``col`` are 1-based (a text editor's line and column), omitted where they do not
    apply: ``FILE:ROW: reason`` or ``FILE: reason``.
    """

    def __init__(self, source: str, reason: str, row: int | None = None, col: int | None = None) -> None:
        self.source = source
        self.reason = reason
        self.row = row
        self.col = col
        where = str(source)
        if row is not None:
            where += f":{row}"
            if col is not None:
                where += f":{col}"
        super().__init__(f"{where}: {' '.join(str(reason).split())}")
