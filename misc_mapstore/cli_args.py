"""What every MISC command's parser shares: errors as one line on stderr with status 2
(:class:`OneLineParser`), the value types of its options (finite, positive, non-negative), and whether
an output file can be written (:func:`output_path_error`)."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

N = TypeVar("N", int, float)


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (``prog: error: message``), status 2.

    A value that starts like a negative number followed by a comma (``--start -1,2``, ``--at -1,1``) is
    the option's value, as ``-1`` alone is: argparse took it for an unknown option and said only
    "expected one argument"; now the option's type refuses it with its reason."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # argparse's own pattern (a negative number is a value, not an option) and a negative ROW,COL
        self._negative_number_matcher = re.compile(r"^-\d+$|^-\d*\.\d+$|^-\d+\s*,")

    def error(self, message: str):  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(2)


def _number(text: str, convert: Callable[[str], N], kind: str, ok: Callable[[N], bool], bound: str) -> N:
    """``convert(text)`` if it parses and ``ok`` holds; otherwise the one-line argparse error
    ``not <kind>: 'text'`` or ``must be <bound>, got 'text'``."""
    try:
        x = convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not {kind}: {text!r}") from None
    if not ok(x):
        raise argparse.ArgumentTypeError(f"must be {bound}, got {text!r}")
    return x


def cell(text: str) -> tuple[int, int]:
    """argparse type: a cell ``ROW,COL``, two non-negative integers (0-based row and column)."""
    from misc_mapstore.protocol.cells import parse_cell

    try:
        return parse_cell(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    return _number(text, float, "a number", lambda x: math.isfinite(x) and x > 0, "a finite number > 0")


def nonneg_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    return _number(text, float, "a number", lambda x: math.isfinite(x) and x >= 0, "a finite number >= 0")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _number(text, int, "an integer", lambda n: n >= 1, ">= 1")


def count(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _number(text, int, "an integer", lambda n: n >= 0, ">= 0")


def viewer_port(text: str) -> int:
    """argparse type of ``--serve-viewer PORT``: the web viewer's port, with its gRPC proxy on PORT + 1, so
    1..65534 (before, 70000 or 65535 was taken and the run went on without the viewer, saying
    'Rerun logging disabled: OverflowError')."""
    return _number(text, int, "a port number", lambda n: 1 <= n <= 65534, "a port 1-65534 (the gRPC proxy takes PORT + 1)")


_ENDPOINT = re.compile(r"(?P<proto>[A-Za-z][A-Za-z0-9+.-]*)/(?P<addr>[^?#\s]+)(\?[^#\s]*)?(#\S*)?")
_HOST_PORT = ("tcp", "udp", "tls", "quic", "ws")  # locators whose address is HOST:PORT


def endpoint(text: str) -> str:
    """argparse type: a Zenoh endpoint ``<protocol>/<address>[?<metadata>][#<config>]``, a HOST:PORT
    address (port 0-65535) for tcp, udp, tls, quic and ws.  Before, ``--connect garbage`` was a Zenoh
    traceback (status 1), and ``tcp/127.0.0.1:74470`` or ``:notaport`` a wait for a router that could not be."""
    m = _ENDPOINT.fullmatch(text.strip())
    if m is None:
        raise argparse.ArgumentTypeError(f"bad endpoint {text!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    if m["proto"].lower() in _HOST_PORT:
        host, sep, port = m["addr"].rpartition(":")
        if not sep or not host or not port.isdigit() or int(port) > 65535:
            raise argparse.ArgumentTypeError(
                f"bad endpoint {text!r}: {m['proto']}/ needs HOST:PORT (a port 0-65535), e.g. tcp/127.0.0.1:7447")
    return text.strip()


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def log_level(text: str) -> str:
    """argparse type: a logging level name, any case (returned upper case)."""
    level = str(text).strip().upper()
    if level not in LOG_LEVELS:
        raise argparse.ArgumentTypeError(f"not a log level: {text!r} ({', '.join(LOG_LEVELS)})")
    return level


def outputs_error(outputs, process: str = "world") -> str | None:
    """The first of ``outputs`` ((option, path or None) pairs) that cannot be written, as one line
    ``cannot write OPT PATH: why``, or None.  A ``--rrd`` path's ``{process}`` is checked as ``process``."""
    for opt, path in outputs:
        check = path.replace("{process}", process) if opt == "--rrd" and path else path
        if (why := output_path_error(check)) is not None:
            return f"cannot write {opt} {path}: {why}"
    return None


def output_path_error(path: str | None) -> str | None:
    """Why a file cannot be written at ``path`` (its directory is made if missing), or None."""
    if not path:
        return None
    f = Path(path)
    if f.is_dir():
        return "it is a directory"
    try:
        f.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        return f"{f.parent} is not a directory"
    except OSError as e:
        return e.strerror or str(e)
    if not os.access(f.parent, os.W_OK) or (f.exists() and not os.access(f, os.W_OK)):
        return "permission denied"
    return None


class _ReaderMayGo:
    """A text stream whose reader may go away (``misc-sim ... | head``): a write or flush that meets the
    closed pipe sends the stream's file descriptor to /dev/null and carries on, so the program does not
    end in the middle of its work (before, misc-sim's run ended with a BrokenPipeError traceback, or rich's
    silent status 1, and wrote no report)."""

    def __init__(self, stream) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._to_devnull()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._to_devnull()

    def _to_devnull(self) -> None:
        try:
            fd = self._stream.fileno()
        except (AttributeError, OSError, ValueError):  # not a file (a test's capture): nothing to redirect
            return
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, fd)
        finally:
            os.close(devnull)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


@contextlib.contextmanager
def readers_may_go() -> Iterator[None]:
    """Within: stdout and stderr whose reader may go away (:class:`_ReaderMayGo`); restored after."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _ReaderMayGo(sys.stdout), _ReaderMayGo(sys.stderr)
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved
