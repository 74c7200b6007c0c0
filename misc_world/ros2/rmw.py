"""rmw_zenoh's wire conventions, as its design document (``docs/design.md`` of ros2/rmw_zenoh) states
them: pure functions, no Zenoh session.

- data key expression: ``<domain_id>/<fully qualified name, without its leading '/'>/<DDS type
  name>/<type hash>``, e.g. ``0/misc/map/nav_msgs::msg::dds_::OccupancyGrid_/RIHS01_<64 hex>``;
- type hash: REP-2016's ``RIHS01_<sha256 hex>`` (Jazzy and later); Humble's rmw_zenoh has no type
  hashes and writes the placeholder ``TypeHashNotSupported``;
- attachment of every put: the sequence number (int64, little-endian; a publisher's first is 1), the
  source timestamp (int64 ns since the UNIX epoch, little-endian), one byte with the GID's length (16)
  and the 16-byte publisher GID: 33 bytes;
- graph liveliness tokens, every name "mangled" (each ``/`` replaced by ``%``; an empty name is ``%``)::

    @ros2_lv/<domain>/<session id>/<node id>/<node id>/NN/<enclave>/<namespace>/<node name>
    @ros2_lv/<domain>/<session id>/<node id>/<entity id>/MP/<enclave>/<namespace>/<node name>/
        <topic name>/<DDS type name>/<type hash>/<qos>

- QoS in a token: ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
  <liveliness>,<lease s>,<lease ns>``, each field empty where it equals rmw_zenoh's default (reliable,
  volatile, keep-last, depth 42, infinite durations, automatic liveliness); enum values are rmw's
  (reliability 1 reliable / 2 best effort; durability 1 transient local / 2 volatile; history 1 keep
  last / 2 keep all).  A transient-local depth-1 map publisher is ``:1:,1:,:,:,,``.

The GID rmw_zenoh uses is a 128-bit hash of the entity's liveliness key; ours is BLAKE2b-128 of it (a
subscriber only reads the 16 bytes back, it does not recompute them).
"""

from __future__ import annotations

import hashlib
import re
import struct
from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
HUMBLE_TYPE_HASH = "TypeHashNotSupported"
DISTROS = ("jazzy", "humble")
KINDS = ("NN", "MP", "MS", "SS", "SC")
GID_LEN = 16
ATTACHMENT = struct.Struct("<qqB16s")  # 33 bytes

# rmw enum values (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
AUTOMATIC = 1
DEFAULT_DEPTH = 42  # rmw_zenoh's depth for a depth-0 profile, and the token's default

_TOKEN_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_HASH_RE = re.compile(r"RIHS01_[0-9a-f]{64}")


class RosNameError(ValueError):
    """A namespace or topic name that ROS 2 would refuse."""


def check_namespace(ns: str) -> str:
    """A ROS namespace (``/`` or ``/a/b``; tokens ``[A-Za-z_][A-Za-z0-9_]*``, no ``__``), normalised
    (no trailing ``/``).  Raises :class:`RosNameError` with the reason."""
    if not isinstance(ns, str) or not ns.startswith("/"):
        raise RosNameError(f"ROS namespace must start with '/', got {ns!r}")
    body = ns.strip("/")
    if not body:
        return "/"
    if "//" in ns.rstrip("/"):
        raise RosNameError(f"ROS namespace {ns!r} has an empty token ('//')")
    for tok in body.split("/"):
        if not _TOKEN_RE.fullmatch(tok):
            raise RosNameError(f"ROS namespace token {tok!r} in {ns!r}: letters, digits and '_', "
                               "not starting with a digit")
        if "__" in tok:
            raise RosNameError(f"ROS namespace token {tok!r} in {ns!r} has '__'")
    return "/" + body


def join(ns: str, *names: str) -> str:
    """Fully qualified name ``ns/names...`` (``ns`` already checked)."""
    return ("" if ns == "/" else ns) + "/" + "/".join(names)


def name_token(text: str) -> str:
    """``text`` made a valid ROS name token: characters other than letters, digits and ``_`` become
    ``_``, runs of ``_`` shrink to one (no ``__``)."""
    tok = re.sub(r"[^A-Za-z0-9_]", "_", str(text))
    tok = re.sub(r"_+", "_", tok)
    return tok or "_"


def robot_token(robot: str) -> str:
    """``robot_<id>`` (a ROS name token cannot start with a digit)."""
    return name_token(f"robot_{robot}")


def dds_type_name(ros_type: str) -> str:
    """``nav_msgs/msg/OccupancyGrid`` -> ``nav_msgs::msg::dds_::OccupancyGrid_``."""
    parts = ros_type.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"ROS type name must be pkg/msg/Name, got {ros_type!r}")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


def mangle(name: str) -> str:
    """Each ``/`` replaced by ``%``; an empty name is ``%``."""
    return name.replace("/", "%") if name else "%"


def data_key(domain: int, fq_name: str, ros_type: str, type_hash: str) -> str:
    return f"{int(domain)}/{fq_name.strip('/')}/{dds_type_name(ros_type)}/{type_hash}"


@dataclass(frozen=True)
class Qos:
    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = DEFAULT_DEPTH

    def keyexpr(self) -> str:
        """The compact QoS of a liveliness token (durations and liveliness at their defaults)."""
        def f(v: int, default: int) -> str:
            return "" if v == default else str(v)

        return (f"{f(self.reliability, RELIABLE)}:{f(self.durability, VOLATILE)}:"
                f"{f(self.history, KEEP_LAST)},{f(self.depth, DEFAULT_DEPTH)}:,:,:,,")

    @property
    def transient_local(self) -> bool:
        return self.durability == TRANSIENT_LOCAL


def parse_qos(text: str) -> Qos:
    """The inverse of :meth:`Qos.keyexpr` (durations must be the defaults); ValueError when bad."""
    parts = text.split(":")
    if len(parts) != 6:
        raise ValueError(f"QoS {text!r}: 6 ':'-separated fields expected")
    hist = parts[2].split(",")
    if len(hist) != 2 or len(parts[3].split(",")) != 2 or len(parts[4].split(",")) != 2 \
            or len(parts[5].split(",")) != 3:
        raise ValueError(f"QoS {text!r}: bad history, deadline, lifespan or liveliness field")

    def num(s: str, default: int) -> int:
        if s == "":
            return default
        if not s.isdigit():
            raise ValueError(f"QoS {text!r}: {s!r} is not a number")
        return int(s)

    q = Qos(num(parts[0], RELIABLE), num(parts[1], VOLATILE), num(hist[0], KEEP_LAST),
            num(hist[1], DEFAULT_DEPTH))
    if q.reliability not in (RELIABLE, BEST_EFFORT) or q.durability not in (TRANSIENT_LOCAL, VOLATILE) \
            or q.history not in (KEEP_LAST, KEEP_ALL):
        raise ValueError(f"QoS {text!r}: unknown policy value")
    return q


@dataclass(frozen=True)
class Token:
    """One graph liveliness token, parsed."""

    domain: int
    zid: str
    node_id: int
    entity_id: int
    kind: str
    enclave: str  # mangled
    namespace: str  # mangled
    node: str
    topic: str = ""  # mangled fully qualified name
    dds_type: str = ""
    type_hash: str = ""
    qos: Qos | None = None

    @property
    def topic_name(self) -> str:
        return self.topic.replace("%", "/")


def node_token(domain: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "") -> str:
    return "/".join((ADMIN_SPACE, str(int(domain)), zid, str(node_id), str(node_id), "NN", mangle(enclave),
                     mangle(namespace if namespace != "/" else ""), node))


def entity_token(domain: int, zid: str, node_id: int, entity_id: int, kind: str, namespace: str, node: str,
                 fq_name: str, ros_type: str, type_hash: str, qos: Qos, enclave: str = "") -> str:
    if kind not in KINDS[1:]:
        raise ValueError(f"entity kind must be one of {KINDS[1:]}, got {kind!r}")
    return "/".join((ADMIN_SPACE, str(int(domain)), zid, str(node_id), str(entity_id), kind, mangle(enclave),
                     mangle(namespace if namespace != "/" else ""), node, mangle(fq_name),
                     dds_type_name(ros_type), type_hash, qos.keyexpr()))


def parse_token(key: str) -> Token:
    """A liveliness key by the design document's grammar; ValueError naming what is wrong."""
    parts = key.split("/")
    if not parts or parts[0] != ADMIN_SPACE:
        raise ValueError(f"{key!r}: not under {ADMIN_SPACE}")
    if len(parts) not in (9, 13):
        raise ValueError(f"{key!r}: {len(parts)} chunks, 9 (node) or 13 (entity) expected")
    _, dom, zid, nid, eid, kind = parts[:6]
    if not dom.isdigit() or not nid.isdigit() or not eid.isdigit():
        raise ValueError(f"{key!r}: domain, node id and entity id must be numbers")
    if not re.fullmatch(r"[0-9a-f]{1,32}", zid):
        raise ValueError(f"{key!r}: session id {zid!r} is not a lower-case hex Zenoh id")
    if kind not in KINDS or (kind == "NN") != (len(parts) == 9):
        raise ValueError(f"{key!r}: entity kind {kind!r} does not fit {len(parts)} chunks")
    enclave, namespace, node = parts[6:9]
    for what, v in (("enclave", enclave), ("namespace", namespace)):
        if not v.startswith("%"):
            raise ValueError(f"{key!r}: mangled {what} {v!r} must start with '%'")
    if kind == "NN":
        if nid != eid:
            raise ValueError(f"{key!r}: a node token repeats its node id")
        return Token(int(dom), zid, int(nid), int(eid), kind, enclave, namespace, node)
    topic, dds_type, type_hash, qos = parts[9:13]
    if not topic.startswith("%"):
        raise ValueError(f"{key!r}: mangled topic {topic!r} must start with '%'")
    if not re.fullmatch(r"[A-Za-z0-9_]+::(msg|srv)::dds_::[A-Za-z0-9_]+_", dds_type):
        raise ValueError(f"{key!r}: {dds_type!r} is not a DDS type name")
    if not (_HASH_RE.fullmatch(type_hash) or type_hash == HUMBLE_TYPE_HASH):
        raise ValueError(f"{key!r}: {type_hash!r} is neither RIHS01_<64 hex> nor {HUMBLE_TYPE_HASH}")
    return Token(int(dom), zid, int(nid), int(eid), kind, enclave, namespace, node, topic, dds_type,
                 type_hash, parse_qos(qos))


def gid_for(liveliness_key: str) -> bytes:
    """The 16-byte GID of an entity: BLAKE2b-128 of its liveliness key."""
    return hashlib.blake2b(liveliness_key.encode(), digest_size=GID_LEN).digest()


def attachment(seq: int, timestamp_ns: int, gid: bytes) -> bytes:
    if len(gid) != GID_LEN:
        raise ValueError(f"GID must be {GID_LEN} bytes, got {len(gid)}")
    return ATTACHMENT.pack(int(seq), int(timestamp_ns), GID_LEN, gid)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, GID); ValueError when not the documented 33 bytes."""
    if len(data) != ATTACHMENT.size:
        raise ValueError(f"attachment is {len(data)} bytes, {ATTACHMENT.size} expected")
    seq, ts, n, gid = ATTACHMENT.unpack(data)
    if n != GID_LEN:
        raise ValueError(f"GID length byte is {n}, {GID_LEN} expected")
    return seq, ts, gid
