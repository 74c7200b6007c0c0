"""The one error every floor-plan loader raises for bad input."""

from __future__ import annotations

from pathlib import Path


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
        reason = " ".join(str(reason).split())
        super().__init__(f"{where}: {reason}" if where else reason)  # no file to name (an empty map name)


def read_map_text(path: str | Path, kind: str) -> str:
    """A map file's text without a leading byte-order mark, or one MapError line (unreadable, or not
    UTF-8 text: ``kind`` names what was expected, e.g. "JSON")."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise MapError(str(path), f"not a text {kind} file") from None
    except OSError as exc:
        raise MapError(str(path), f"cannot read map file: {exc.strerror or exc}") from None
    # a UTF-8 byte-order mark some editors write (Notepad): the ASCII parser skips it, and so do the
    # YAML and JSON ones ('not a key: value line', 'Unexpected UTF-8 BOM' before)
    return text[1:] if text.startswith("\ufeff") else text
