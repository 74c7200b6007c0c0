"""How every process of a run builds its Zenoh configuration.

Rules: explicit ``listen``/``connect`` endpoints, multicast scouting off, gossip
off unless asked for.  A json5 config file (TLS, access control, ... from ``deploy/``) is loaded first
and the explicit settings are applied over it, except the endpoints: ``--listen``/``--connect`` and the
file's ``listen``/``connect`` endpoints may both be given only when they name the same endpoints (a
conflict is refused with one line, never resolved silently); given in one place only, that one is used.  Robots use a short transport lease
(``transport/link/tx/lease``, milliseconds) so a frozen robot is noticed within about a second.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import zenoh

from misc_mapstore.cli_args import endpoint

MODES = ("peer", "client", "router")
LEASE_KEY = "transport/link/tx/lease"  # ms; the peer side expires our link after this much silence
KEEP_ALIVE_KEY = "transport/link/tx/keep_alive"  # keep-alive messages per lease period
ROBOT_LEASE_MS = 1000


def _insert(cfg: zenoh.Config, key: str, value: Any) -> None:
    cfg.insert_json5(key, json.dumps(value))


def session_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    lease_ms: int | None = None,
    extra_json5: str | Mapping[str, Any] | None = None,
    config_file: str | None = None,
    *,
    gossip: bool = False,
) -> zenoh.Config:
    """A ``zenoh.Config`` for one session.

    ``extra_json5`` sets further config paths over everything else: a mapping ``{"path/to/key": value}``
    or a JSON/json5 text of such an object (e.g. ``'{"transport/link/tx/keep_alive": 4}'``).
    Listen endpoints a config file does not name default to none (Zenoh's own default listens on every
    interface).
    """
    if mode not in MODES:
        raise ValueError(f"zenoh mode must be one of {', '.join(MODES)}, got {mode!r}")
    if config_file:
        try:
            cfg = zenoh.Config.from_file(config_file)
        except Exception as e:  # noqa: BLE001 - zenoh raises its own error types
            raise ValueError(f"cannot load zenoh config {config_file}: {zenoh_reason(e)}") from None
    else:
        cfg = zenoh.Config()
    default_listen = zenoh.Config().get_json("listen/endpoints")
    if config_file:
        if cfg.get_json("listen/endpoints") != default_listen:
            _refuse_conflict("listen", listen, file_endpoints(cfg, "listen", mode), config_file)
        _refuse_conflict("connect", connect, file_endpoints(cfg, "connect", mode), config_file)
    _insert(cfg, "mode", mode)
    _insert(cfg, "scouting/multicast/enabled", False)
    _insert(cfg, "scouting/gossip/enabled", bool(gossip))
    if listen or cfg.get_json("listen/endpoints") == default_listen:
        _insert(cfg, "listen/endpoints", list(listen))
    if connect:
        _insert(cfg, "connect/endpoints", list(connect))
    if lease_ms is not None:
        if lease_ms <= 0:
            raise ValueError(f"lease must be positive, got {lease_ms} ms")
        _insert(cfg, LEASE_KEY, int(lease_ms))
    if extra_json5:
        extra = _parse_extra(extra_json5)
        for key, value in extra.items():
            _insert(cfg, key, value)
    return cfg


def file_endpoints(cfg: zenoh.Config, what: str, mode: str) -> list[str]:
    """The ``listen`` or ``connect`` endpoints a loaded config names (a list, or the list for ``mode``
    where the file gives them per mode)."""
    try:
        value = json.loads(cfg.get_json(f"{what}/endpoints"))
    except (ValueError, TypeError):
        return []
    if isinstance(value, dict):
        value = value.get(mode, [])
    return [str(e) for e in value] if isinstance(value, list) else []


def _refuse_conflict(what: str, given: Sequence[str], in_file: list[str], config_file: str) -> None:
    if given and in_file and sorted(given) != sorted(in_file):
        raise ValueError(
            f"--{what} {' '.join(given)} conflicts with {what}/endpoints {in_file} of {config_file}: give the "
            f"endpoints in one place, or the same in both")


def _parse_extra(extra: str | Mapping[str, Any]) -> Mapping[str, Any]:
    if isinstance(extra, Mapping):
        return extra
    try:
        parsed = json.loads(extra)
    except json.JSONDecodeError as e:
        raise ValueError(f"extra zenoh settings must be a JSON object of path: value, got {extra!r}: {e}") from None
    if not isinstance(parsed, dict):
        raise ValueError("extra zenoh settings must be a JSON object of path: value")
    return parsed


def open_session(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    lease_ms: int | None = None,
    extra_json5: str | Mapping[str, Any] | None = None,
    config_file: str | None = None,
    *,
    gossip: bool = False,
) -> zenoh.Session:
    """``zenoh.open(session_config(...))``; the caller closes the session."""
    return zenoh.open(session_config(mode, listen, connect, lease_ms, extra_json5, config_file, gossip=gossip))


DEFAULT_ROUTER = "tcp/127.0.0.1:7447"  # the README's store endpoint: where a client with no endpoint connects


def add_zenoh_args(parser: argparse.ArgumentParser, *, default_mode: str | None = None,
                   connects_by_default: bool = False, mode_default_help: str | None = None) -> None:
    """Add ``--connect``, ``--listen`` (both repeatable), ``--zenoh-config FILE`` and ``--mode``
    (``connects_by_default``: the program applies :func:`default_connect`, and its help says so;
    ``mode_default_help``: what the program takes when ``--mode`` is not given, where it chooses the mode
    itself rather than by ``default_mode``)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "--connect", action="append", default=[], metavar="ENDPOINT", type=endpoint,
        help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)" + (
            f"; default, with no --listen or --zenoh-config either: {DEFAULT_ROUTER}" if connects_by_default else ""),
    )
    g.add_argument(
        "--listen", action="append", default=[], metavar="ENDPOINT", type=endpoint,
        help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:0 (repeatable)",
    )
    g.add_argument("--zenoh-config", metavar="FILE", default=None, help="json5 zenoh config loaded first")
    g.add_argument(
        "--mode", choices=MODES, default=default_mode,
        help="zenoh session mode" + (f" (default {default_mode})" if default_mode else
                                     f" (default: {mode_default_help})" if mode_default_help else ""),
    )


def _file_listens(config_file: str | None) -> bool:
    if not config_file:
        return False
    try:
        cfg = zenoh.Config.from_file(config_file)
    except Exception:  # noqa: BLE001 - session_config reports the error
        return False
    return cfg.get_json("listen/endpoints") != zenoh.Config().get_json("listen/endpoints")


def default_connect(args: argparse.Namespace) -> None:
    """No ``--connect``, ``--listen`` nor ``--zenoh-config``: connect to :data:`DEFAULT_ROUTER` (a
    session with no endpoint, scouting off, reaches nobody: a world or agent waited there for ever)."""
    if not getattr(args, "connect", None) and not getattr(args, "listen", None) and \
            not getattr(args, "zenoh_config", None):
        args.connect = [DEFAULT_ROUTER]


def config_from_args(
    args: argparse.Namespace,
    default_mode: str = "peer",
    *,
    default_listen: Sequence[str] = (),
    lease_ms: int | None = None,
    extra_json5: str | Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """The session config the parsed ``add_zenoh_args`` options describe."""
    mode = getattr(args, "mode", None) or default_mode
    listen = list(getattr(args, "listen", None) or ())
    if not listen and not _file_listens(getattr(args, "zenoh_config", None)):
        listen = list(default_listen)  # a default never overrides (or conflicts with) the file's endpoints
    return session_config(
        mode,
        listen=listen,
        connect=list(getattr(args, "connect", None) or ()),
        lease_ms=lease_ms,
        extra_json5=extra_json5,
        config_file=getattr(args, "zenoh_config", None),
    )


class ListenError(RuntimeError):
    """A session could not listen on one of its endpoints (the port is in use, the address is not this
    machine's): bad input, not a router that is not up yet."""


LISTEN_FAILED = re.compile(r"create a new \w+ listener", re.IGNORECASE)  # zenoh's text for a failed bind


def open_retry(conf: zenoh.Config, timeout: float, stop: Callable[[], bool] | None = None,
               waiting: Callable[[], None] | None = None) -> zenoh.Session:
    """``zenoh.open(conf)``, retried every 0.2 s while the router is not up yet; RuntimeError after
    ``timeout`` seconds (or as soon as ``stop()`` says so); ListenError at once where a listen endpoint
    cannot be bound (another process has the port).  ``waiting()`` is called once, when the
    first attempt has failed (to say what the program waits for)."""
    end = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(conf)
        except Exception as e:  # noqa: BLE001 - zenoh raises ZError
            if LISTEN_FAILED.search(str(e)):  # a --listen port in use: waiting will not free it
                raise ListenError(f"cannot open zenoh session: {zenoh_reason(e)}") from None
            if time.monotonic() > end or (stop is not None and stop()):
                raise RuntimeError(f"cannot open zenoh session: {zenoh_reason(e)}") from None
            if waiting is not None:
                waiting()
                waiting = None
            time.sleep(0.2)


def waiting_for_router(prog: str, connect: list[str], timeout: float, option: str) -> Callable[[], None]:
    """``open_retry``'s ``waiting``: one line on stderr saying which router the program waits for, how
    long and which option sets that."""
    def say() -> None:
        print(f"{prog}: no router at {' '.join(connect) or '(peers)'} yet; trying for up to {timeout:g} s "
              f"({option})", file=sys.stderr, flush=True)
    return say


def put_declared(session: zenoh.Session, pubs: dict, key: str, payload: bytes, *,
                 encoding: zenoh.Encoding | None, congestion_control: zenoh.CongestionControl) -> None:
    """Put ``payload`` on ``key`` through a publisher declared once for that key and kept in ``pubs``
    (undeclared by the owner): a put of a declared key costs a fraction of ``session.put``'s, which
    resolves the key and its encoding each time.  A key's encoding and congestion control are those of
    its first put."""
    pub = pubs.get(key)
    if pub is None:
        pub = pubs[key] = session.declare_publisher(key, congestion_control=congestion_control, encoding=encoding)
    pub.put(payload)


def linked(session: zenoh.Session) -> bool:
    """Our session has a link now: to a router, or to a peer (raises as Zenoh does, a closed session)."""
    return bool(session.info.routers_zid()) or bool(session.info.peers_zid())


def zenoh_reason(e: BaseException) -> str:
    """Zenoh's error text without the Rust source location it ends with ('... at /root/.cargo/...rs:447.')."""
    text = str(e).strip()
    cut = text.find(" at /")
    return (text[:cut] if cut > 0 else text).rstrip(" .") or type(e).__name__


def drop_query(query: zenoh.Query) -> None:
    """Finish a query (its final reply goes out), whatever state it is in."""
    with contextlib.suppress(Exception):
        query.drop()


def token_runs(session: zenoh.Session, token: str, run: str, timeout: float = 1.0) -> tuple[bool, list[str]]:
    """Whether liveliness ``token`` (a key of run ``run``: ``misc/RUN/...``) is held, and the runs whose
    same token is held on this router (a --run typo names the ones there are).  Raises when the router
    cannot be asked."""
    if any(r.ok is not None for r in session.liveliness().get(token, timeout=timeout)):
        return True, [run]
    others = session.liveliness().get(token.replace(f"/{run}/", "/*/", 1), timeout=timeout)
    return False, sorted({str(r.ok.key_expr).split("/")[1] for r in others if r.ok is not None})
