#!/usr/bin/env python3
"""Fill in a Zenoh config template of deploy/zenoh/ and print (or write) the result.

    deploy/render-config.py TEMPLATE [-o OUT] [VAR=VALUE ...]

TEMPLATE is a name in deploy/zenoh/ (``router``, ``robot``, ``router-tls``, ``robot-tls``,
``router-mtls-acl``, ``robot-mtls``, ``router-userpass-acl``, ``robot-userpass``) or a path.

Placeholders are ``${VAR}`` or ``${VAR:-default}`` (the default may itself hold ``${OTHER}``); lines
that are only a ``//`` comment are left as they are.
Values come from VAR=VALUE arguments, then the environment.  A placeholder with neither a value nor a
default is an error.  Lines between ``// @for ROBOT in ROBOTS`` and ``// @end`` are repeated once per id
of the comma-separated ROBOTS variable, with ``${ROBOT}`` set to that id (the access-control rules of each
robot).  ``--credentials FILE`` sets PASSWORD to USER's password from a ``user:password`` dictionary.

The result is checked by parsing it with zenoh (when zenoh is importable).  Examples:

    deploy/render-config.py router-mtls-acl ROBOTS=1,2,3 CERT_DIR=/etc/misc/certs -o /etc/misc/router.json5
    deploy/render-config.py robot-mtls ROUTER=tls/192.168.1.10:7447 ROBOT=2 -o /etc/misc/robot.json5
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Mapping
from pathlib import Path

TEMPLATE_DIR = Path(__file__).resolve().parent / "zenoh"
ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
VAR_RE = re.compile(r"\$\{([A-Z_][A-Z0-9_]*)(?::-((?:[^{}]|\$\{[^{}]*\})*))?\}")
FOR_RE = re.compile(r"^\s*//\s*@for\s+ROBOT\s+in\s+ROBOTS\s*$")
END_RE = re.compile(r"^\s*//\s*@end\s*$")


class RenderError(ValueError):
    pass


def template_path(name: str) -> Path:
    """The file of template ``name`` (a name in deploy/zenoh/ or a path)."""
    p = Path(name)
    if p.suffix == ".json5" or p.exists():
        return p
    return TEMPLATE_DIR / f"{name}.json5"


def robot_ids(text: str) -> list[str]:
    ids = [s.strip() for s in text.split(",") if s.strip()]
    for i in ids:
        if not ID_RE.match(i):
            raise RenderError(f"bad robot id {i!r}: letters, digits, '_', '.', '-'")
    if len(set(ids)) != len(ids):
        raise RenderError(f"duplicate robot id in {text!r}")
    return ids


def expand_robot_blocks(text: str, robots: list[str] | None) -> str:
    """Repeat every ``// @for ROBOT in ROBOTS`` ... ``// @end`` block once per robot id."""
    out: list[str] = []
    block: list[str] | None = None
    for line in text.splitlines(keepends=True):
        if block is None:
            if FOR_RE.match(line):
                if robots is None:
                    raise RenderError("template has per-robot blocks: give ROBOTS=1,2,3")
                block = []
            else:
                out.append(line)
        elif END_RE.match(line):
            body = "".join(block)
            out.extend(body.replace("${ROBOT}", r) for r in robots)
            block = None
        else:
            block.append(line)
    if block is not None:
        raise RenderError("unterminated '// @for ROBOT in ROBOTS' block")
    return "".join(out)


def substitute(text: str, values: Mapping[str, str]) -> str:
    """Replace ``${VAR}`` / ``${VAR:-default}`` (defaults are substituted too)."""

    def one(m: re.Match[str]) -> str:
        name, default = m.group(1), m.group(2)
        if name in values:
            return values[name]
        if default is not None:
            return substitute(default, values)
        raise RenderError(f"no value for ${{{name}}}: pass {name}=...")

    return VAR_RE.sub(one, text)


def strip_comment_lines(text: str) -> str:
    """Drop lines that are only a // comment (keeps the rendered file short); keeps the first block."""
    lines = text.splitlines(keepends=True)
    head = 0
    while head < len(lines) and lines[head].lstrip().startswith("//"):
        head += 1
    return "".join(lines[:head] + [ln for ln in lines[head:] if not ln.lstrip().startswith("//")])


def render(text: str, values: Mapping[str, str]) -> str:
    """The config text for template ``text`` and variables ``values`` (pure)."""
    robots = robot_ids(values["ROBOTS"]) if "ROBOTS" in values else None
    lines = expand_robot_blocks(text, robots).splitlines(keepends=True)
    # Placeholders in comment lines are documentation, not values.
    return "".join(ln if ln.lstrip().startswith("//") else substitute(ln, values) for ln in lines)


def password_of(credentials: Path, user: str) -> str:
    for line in credentials.read_text().splitlines():
        u, sep, p = line.strip().partition(":")
        if sep and u.strip() == user:
            return p.strip()
    raise RenderError(f"user {user!r} not in {credentials}")


def check_with_zenoh(text: str) -> None:
    try:
        import zenoh
    except ImportError:  # rendering needs no zenoh; checking does
        return
    try:
        zenoh.Config.from_json5(text)
    except Exception as e:  # zenoh raises ZError
        raise RenderError(f"zenoh rejects the rendered config: {e}") from e


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("template", help="a template name of deploy/zenoh/ (router, robot-mtls, ...) or a .json5 path")
    ap.add_argument("assignments", nargs="*", metavar="VAR=VALUE",
                    help="a placeholder's value (over the environment's)")
    ap.add_argument("-o", "--output", type=Path, metavar="FILE",
                    help="write the config here, its directory made if need be (default: print it)")
    ap.add_argument("--credentials", type=Path, metavar="FILE",
                    help="user:password file (make-credentials.sh); sets PASSWORD to the password of USER_NAME "
                         "(default robot-ROBOT)")
    ap.add_argument("--keep-comments", action="store_true",
                    help="keep the template's comment lines (default: left out)")
    args = ap.parse_args(argv)
    values: dict[str, str] = {k: v for k, v in os.environ.items() if re.fullmatch(r"[A-Z_][A-Z0-9_]*", k)}
    for a in args.assignments:
        k, sep, v = a.partition("=")
        if not sep or not re.fullmatch(r"[A-Z_][A-Z0-9_]*", k):
            ap.error(f"expected VAR=VALUE, got {a!r}")
        values[k] = v
    try:
        if args.credentials is not None:
            user = substitute("${USER_NAME:-robot-${ROBOT}}", values)
            values["PASSWORD"] = password_of(args.credentials, user)
        path = template_path(args.template)
        if not path.is_file() and path.parent == TEMPLATE_DIR:  # before: "[Errno 2] No such file ... nosuch.json5"
            names = ", ".join(sorted(t.stem for t in TEMPLATE_DIR.glob("*.json5")))
            raise RenderError(f"no template {args.template!r}: give one of {names}, or a .json5 path")
        text = render(path.read_text(), values)
        if not args.keep_comments:
            text = strip_comment_lines(text)
        check_with_zenoh(text)
    except (RenderError, OSError) as e:
        print(f"render-config: {e}", file=sys.stderr)
        return 2
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
