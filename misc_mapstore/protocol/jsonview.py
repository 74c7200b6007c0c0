"""JSON views of the run's messages, for people and generic tools (no Zenoh session code).

- :func:`describe` turns one payload (msgpack of any known schema, or JSON) into
  ``{"schema": "misc-tick/1", "fields": {...}}``; the fields are the message's own (the ``schema`` and
  ``v`` header folded into ``schema``), bytes shown as text: a snapshot's ``cells`` as :func:`grid_text`,
  anything else as base64.  A payload that does not decode gives ``{"schema": null, "error": reason}``.
- :func:`encode_json` / :func:`decode_json` are the JSON form of any message (``{"schema":
  "misc-progress/1", ...fields}``), checked by the same validators as msgpack; :func:`decode_payload`
  takes either, by the Zenoh encoding or the first byte.  :func:`encoding_of` names the Zenoh encoding
  of a payload: ``application/msgpack;<schema>/<v>`` or ``application/json``.
- :func:`map_json` is the JSON form of the shared map (``misc-map/1``): rows, cols, the code of each
  state, the cells as one string of state digits per row (row 0 first), the version vector.
  :func:`parse_grid_text` turns the cells back into the bytes of a snapshot.
"""

from __future__ import annotations

import base64
import json
from typing import Any

import msgpack

from misc_mapstore.protocol import codec as wire
from misc_mapstore.protocol.lattice import MAX_STATE, CellState, Snapshot

MAP_SCHEMA = "misc-map"
MAP_VERSION = 1
STATE_CODES: dict[str, int] = {s.name.lower(): int(s) for s in CellState}  # unknown 0 ... covered 3


def grid_text(cells: bytes | bytearray | memoryview, rows: int, cols: int) -> list[str]:
    """One string per row, one digit (the state code) per cell: ``["3332", "3100", ...]``."""
    data = bytes(cells)
    if len(data) != rows * cols:
        raise ValueError(f"{len(data)} cells for a {rows} x {cols} grid")
    return [data[r * cols:(r + 1) * cols].translate(_DIGITS).decode("ascii") for r in range(rows)]


_DIGITS = bytes((48 + b) if b <= 9 else 63 for b in range(256))  # 0 -> "0" ... ; above 9 -> "?"


def parse_grid_text(lines: list[str], rows: int, cols: int) -> bytes:
    """The cell bytes of :func:`grid_text` lines (checked: shape and state range)."""
    if len(lines) != rows or any(type(ln) is not str or len(ln) != cols for ln in lines):
        raise ValueError(f"expected {rows} rows of {cols} digits")
    out = bytes(ord(ch) - 48 for ln in lines for ch in ln if "0" <= ch <= "9")
    if len(out) != rows * cols or max(out, default=0) > MAX_STATE:
        raise ValueError(f"cells must be digits 0..{MAX_STATE}")
    return out


def map_json(snap: Snapshot, **extra: Any) -> dict:
    """The shared map as JSON (schema ``misc-map/1``)."""
    return {"schema": f"{MAP_SCHEMA}/{MAP_VERSION}", "rows": snap.rows, "cols": snap.cols, "states": STATE_CODES,
            "cells": grid_text(snap.cells, snap.rows, snap.cols), "versions": dict(snap.versions), **extra}


JSON = "application/json"
MSGPACK = "application/msgpack"


def encoding_of(msg: Any) -> str:
    """The Zenoh encoding of ``wire.encode(msg)``: ``application/msgpack;misc-tick/1``."""
    return f"{MSGPACK};{wire.schema_of(type(msg))}/{wire.VERSION}"


def encode_json(msg: Any) -> bytes:
    """``msg`` as JSON: ``{"schema": "<name>/<v>", ...fields}`` (bytes as in :func:`describe`)."""
    d = describe(wire.encode(msg))
    return json.dumps({"schema": d["schema"], **d["fields"]}, separators=(",", ":")).encode()


def decode_json(data: bytes | bytearray | memoryview, expected: type, *, defaults: dict | None = None,
                **limits: Any) -> Any:
    """A JSON message of type ``expected``, validated as its msgpack form is (``wire.WireError`` if not).

    ``schema`` may be left out; ``defaults`` fills fields the JSON leaves out (e.g. a control request
    ``{"command": "status"}``)."""
    try:
        obj = json.loads(bytes(data))
    except (ValueError, UnicodeDecodeError) as e:
        raise wire.WireError(f"not JSON: {e}") from None
    if type(obj) is not dict:
        raise wire.WireError(f"expected a JSON object, got {type(obj).__name__}")
    want = wire.schema_of(expected)
    schema = obj.pop("schema", f"{want}/{wire.VERSION}")
    if schema != f"{want}/{wire.VERSION}":
        raise wire.WireError(f"expected schema {want}/{wire.VERSION!r}, got {schema!r}")
    body = {**(defaults or {}), **obj, "schema": want, "v": wire.VERSION}
    if isinstance(body.get("cells"), list) and body["cells"] and type(body["cells"][0]) is str:
        try:
            body["cells"] = parse_grid_text(body["cells"], body.get("rows"), body.get("cols"))
        except (ValueError, TypeError) as e:
            raise wire.WireError(f"{want} cells: {e}") from None
    return wire.decode(msgpack.packb(body, use_bin_type=True), expected, **limits)


def decode_payload(data: bytes | bytearray | memoryview, expected: type, encoding: str | None = None,
                   **kw: Any) -> Any:
    """A message of type ``expected`` from msgpack or JSON (told apart by ``encoding`` or the first byte)."""
    buf = bytes(data)
    if is_json(buf, encoding):
        return decode_json(buf, expected, **kw)
    kw.pop("defaults", None)
    return wire.decode(buf, expected, **kw)


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        if isinstance(v.get("cells"), bytes) and type(v.get("rows")) is int and type(v.get("cols")) is int:
            v = {**v, "cells": grid_text(v["cells"], v["rows"], v["cols"])}
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, bytes | bytearray):
        return {"base64": base64.b64encode(bytes(v)).decode("ascii")}
    return v


def is_json(data: bytes, encoding: str | None = None) -> bool:
    if encoding is not None and encoding.split(";")[0].strip() in ("application/json", "text/json"):
        return True
    return data[:1] in (b"{", b"[")


def describe(data: bytes | bytearray | memoryview, encoding: str | None = None) -> dict:
    """``{"schema": "<name>/<v>", "fields": {...}}`` of one payload, or ``{"schema": None, "error": ...}``."""
    buf = bytes(data)
    if is_json(buf, encoding):
        try:
            obj = json.loads(buf)
        except (ValueError, UnicodeDecodeError) as e:
            return {"schema": None, "error": f"not JSON: {e}"}
        if isinstance(obj, dict):
            fields = {k: v for k, v in obj.items() if k != "schema"}
            return {"schema": obj.get("schema"), "fields": fields}
        return {"schema": None, "fields": obj}
    try:
        wire.decode_any(buf)
    except wire.WireError as e:
        return {"schema": None, "error": e.reason, "bytes": len(buf)}
    raw = msgpack.unpackb(buf, raw=False)
    schema = f"{raw.pop('schema')}/{raw.pop('v')}"
    return {"schema": schema, "fields": _jsonable(raw)}
