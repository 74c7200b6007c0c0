"""ROS ``map_server`` occupancy maps: a ``.yaml`` naming a ``.pgm`` (P5 or P2) or ``.png`` image.

The YAML is read by hand (simple ``key: value`` lines, ``origin`` a ``[x, y, yaw]`` list or a block list
of ``- x`` lines, as Python's yaml.dump writes it); the keys
``image``, ``resolution``, ``origin``, ``negate``, ``occupied_thresh`` and ``free_thresh`` are required,
``mode`` is optional.  A pixel of value ``v`` (0..255) has
occupancy ``p = (255 - v) / 255`` (``v / 255`` with ``negate: 1``): occupied if ``p > occupied_thresh``,
free if ``p < free_thresh``, otherwise unknown, and unknown counts as blocked.  Colour images are
averaged over their colour channels, 16-bit images scaled to 0..255.  ``mode: trinary`` (the default)
ignores alpha; ``mode: scale`` makes a pixel that is not opaque unknown, as Nav2's map_server does;
``mode: raw`` (pixel values are occupancy percentages, read differently by ROS 1's and Nav2's
map_server) is refused, as is any other mode.

Cells are square blocks of ``round(cell_size_for(robot_diameter) / resolution)`` pixels aligned with the
image's top-left corner, so the cell size is that many pixels times the resolution (metres), and the
simulated body is ``BODY_FRACTION`` of it: where that differs from the diameter asked for by more than
``DIAMETER_TOLERANCE`` (a coarse map), the plan's ``notes`` say so.  A cell is free
only if all its pixels are free; partial blocks at the right and bottom edges are dropped.  Row 0 is
the top row of the image (ROS's ``origin`` is the pose of the bottom-left pixel).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from misc_world.floorplan.errors import MapError, read_map_text
from misc_world.floorplan.plan import FloorPlan, cell_size_for, robot_diameter_for

DEFAULT_ROBOT_DIAMETER = 0.18  # metres: cells of 0.2 m
REQUIRED_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
OPTIONAL_KEYS = ("mode",)
MODES = ("trinary", "scale")
DIAMETER_TOLERANCE = 0.05  # a body this much larger or smaller than the robot asked for is worth a note


def diameter_note(diameter: float, resolution: float, block: int) -> str | None:
    """A line for the user when whole-pixel cells of ``block`` pixels make the simulated body differ from
    ``diameter`` by more than ``DIAMETER_TOLERANCE`` of it, else None."""
    body = robot_diameter_for(block * resolution)
    if abs(body - diameter) <= DIAMETER_TOLERANCE * diameter:
        return None
    finer = "smaller" if body < diameter else "larger"
    return (f"cells are whole pixels ({block} px of {resolution:g} m = {block * resolution:g} m), so the "
            f"simulated robot is {body:g} m across, {finer} than the {diameter:g} m asked for: a map of finer "
            f"resolution, or --robot-diameter {body:g}, makes them agree")


def parse_yaml(text: str, source: str) -> dict[str, tuple[str, int]]:
    """Parse map_server's flat YAML into ``key -> (raw value, 1-based line)``."""
    out: dict[str, tuple[str, int]] = {}
    items: list[str] | None = None  # a block list under the last key ("origin:" then "- x" lines)
    last = ""
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = _strip_comment(line).strip()
        if not stripped or stripped == "---":
            continue
        if stripped.startswith("-") and items is not None and (len(stripped) == 1 or stripped[1].isspace()):
            items.append(stripped[1:].strip())
            out[last] = ("[" + ", ".join(items) + "]", out[last][1])
            continue
        key, sep, value = stripped.partition(":")
        key = key.strip()
        if not sep or not key or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise MapError(source, f"not a 'key: value' line: {stripped!r}", row=lineno)
        if key in out:
            raise MapError(source, f"duplicate key {key!r}", row=lineno)
        out[key] = (value.strip(), lineno)
        items, last = ([] if not value.strip() else None), key
    return out


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i]
    return line


def _unquote(value: str) -> str:
    if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
        return value[1:-1]
    return value


def _number(source: str, key: str, entry: tuple[str, int]) -> float:
    value, line = entry
    try:
        x = float(_unquote(value))
    except ValueError:
        raise MapError(source, f"{key} must be a number, got {value!r}", row=line) from None
    if not np.isfinite(x):
        raise MapError(source, f"{key} must be finite, got {value!r}", row=line)
    return x


def _meta(yaml_text: str, source: str) -> dict[str, object]:
    raw = parse_yaml(yaml_text, source)
    for key in REQUIRED_KEYS:
        if key not in raw:
            raise MapError(source, f"missing key {key!r} (map_server needs {', '.join(REQUIRED_KEYS)})")
    for key, (_, line) in raw.items():
        if key not in REQUIRED_KEYS and key not in OPTIONAL_KEYS:
            raise MapError(source, f"unknown key {key!r}", row=line)
    image = _unquote(raw["image"][0])
    if not image:
        raise MapError(source, "image is empty", row=raw["image"][1])
    resolution = _number(source, "resolution", raw["resolution"])
    if resolution <= 0:
        raise MapError(source, f"resolution must be positive, got {resolution}", row=raw["resolution"][1])
    occ = _number(source, "occupied_thresh", raw["occupied_thresh"])
    free = _number(source, "free_thresh", raw["free_thresh"])
    for key, v in (("occupied_thresh", occ), ("free_thresh", free)):
        if not 0.0 <= v <= 1.0:
            raise MapError(source, f"{key} must be in [0, 1], got {v}", row=raw[key][1])
    if free > occ:
        raise MapError(source, f"free_thresh {free} is above occupied_thresh {occ}", row=raw["free_thresh"][1])
    neg_value, neg_line = raw["negate"]
    neg = _unquote(neg_value).lower()
    if neg in ("0", "false", "no"):
        negate = False
    elif neg in ("1", "true", "yes"):
        negate = True
    else:
        raise MapError(source, f"negate must be 0 or 1, got {neg_value!r}", row=neg_line)
    mode = "trinary"
    if "mode" in raw:
        mode_value, mode_line = raw["mode"]
        mode = _unquote(mode_value).strip().lower()
        if mode == "raw":
            raise MapError(source, "mode raw (pixel values as occupancy percentages) is not supported: use "
                           "trinary or scale, or convert the image", row=mode_line)
        if mode not in MODES:
            raise MapError(source, f"mode must be trinary or scale, got {mode_value!r}", row=mode_line)
    origin_value, origin_line = raw["origin"]
    m = re.fullmatch(r"\[(.*)\]", origin_value)
    parts = [p.strip() for p in m.group(1).split(",")] if m else []
    try:
        origin = tuple(float(p) for p in parts)
    except ValueError:
        origin = ()
    if len(origin) not in (2, 3):
        raise MapError(source, f"origin must be a list [x, y, yaw], got {origin_value!r}", row=origin_line)
    return {"image": image, "resolution": resolution, "occupied_thresh": occ, "free_thresh": free,
            "negate": negate, "origin": origin, "mode": mode}


def _pgm_tokens(data: bytes, source: str, count: int) -> tuple[list[bytes], int]:
    """Read ``count`` whitespace-separated header tokens (skipping ``#`` comments); return end offset."""
    tokens: list[bytes] = []
    i = 0
    n = len(data)
    while len(tokens) < count:
        while i < n and (data[i:i + 1].isspace() or data[i:i + 1] == b"#"):
            if data[i:i + 1] == b"#":
                while i < n and data[i:i + 1] not in (b"\n", b"\r"):
                    i += 1
            else:
                i += 1
        if i >= n:
            raise MapError(source, "truncated PGM header")
        j = i
        while j < n and not data[j:j + 1].isspace() and data[j:j + 1] != b"#":
            j += 1
        tokens.append(data[i:j])
        i = j
    return tokens, i


def read_pgm(data: bytes, source: str) -> np.ndarray:
    """Decode a binary (P5) or ASCII (P2) PGM into a uint8 array scaled to 0..255."""
    tokens, end = _pgm_tokens(data, source, 4)
    magic = tokens[0]
    try:
        width, height, maxval = (int(t) for t in tokens[1:4])
    except ValueError:
        raise MapError(source, "bad PGM header (width, height and maxval must be integers)") from None
    if width <= 0 or height <= 0 or not 0 < maxval < 65536:
        raise MapError(source, f"bad PGM header: {width} x {height}, maxval {maxval}")
    if magic == b"P5":
        if end >= len(data) or not data[end:end + 1].isspace():
            raise MapError(source, "truncated PGM (no pixel data)")
        body = data[end + 1:]
        depth = 1 if maxval < 256 else 2
        need = width * height * depth
        if len(body) < need:
            raise MapError(source, f"truncated PGM: {len(body)} bytes of pixel data, need {need}")
        pixels = np.frombuffer(body[:need], dtype=np.uint8 if depth == 1 else ">u2").astype(np.int64)
    elif magic == b"P2":
        try:
            values = [int(t) for t in data[end:].split()]
        except ValueError:
            raise MapError(source, "bad ASCII PGM pixel value") from None
        if len(values) < width * height:
            raise MapError(source, f"truncated PGM: {len(values)} pixels, need {width * height}")
        pixels = np.array(values[:width * height], dtype=np.int64)
    else:
        raise MapError(source, f"not a P5 or P2 PGM (magic {magic[:8]!r})")
    if pixels.max(initial=0) > maxval:
        raise MapError(source, f"PGM pixel value above maxval {maxval}")
    pixels = pixels.reshape(height, width)
    if maxval != 255:
        pixels = np.rint(pixels * 255.0 / maxval)
    return pixels.astype(np.uint8)


def read_image(path: Path, source: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Decode a map image (PGM by hand, anything else via Pillow) into a uint8 grey array and, where the
    image has transparency, a bool array True where a pixel is opaque (None: every pixel is)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MapError(source, f"cannot read image {str(path)!r}: {exc.strerror or exc}") from None
    if data[:2] in (b"P5", b"P2"):
        return read_pgm(data, str(path)), None
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as img:
            img.load()
            if img.mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(img, dtype=np.float64)
                top = 65535.0 if img.mode.startswith("I;16") else max(float(arr.max(initial=0)), 1.0)
                return np.rint(arr * 255.0 / top).clip(0, 255).astype(np.uint8), None
            opaque = None
            if img.mode in ("RGBA", "LA", "PA", "La", "RGBa") or "transparency" in img.info:
                opaque = np.asarray(img.convert("RGBA"), dtype=np.uint8)[:, :, 3] == 255
            if img.mode in ("L", "1", "LA", "La"):
                return np.asarray(img.convert("L"), dtype=np.uint8), opaque
            rgb = np.asarray(img.convert("RGB"), dtype=np.float64)
            return np.rint(rgb.mean(axis=2)).astype(np.uint8), opaque
    except UnidentifiedImageError:
        raise MapError(str(path), "not a readable image (not a PGM, PNG or other format Pillow knows)") from None
    except (OSError, ValueError, SyntaxError) as exc:
        raise MapError(str(path), f"not a readable image ({exc.__class__.__name__}: {exc})") from None


def occupancy_free(pixels: np.ndarray, negate: bool, occupied_thresh: float, free_thresh: float) -> np.ndarray:
    """Per pixel: True where map_server calls it free (unknown and occupied are False)."""
    v = pixels.astype(np.float64)
    p = v / 255.0 if negate else (255.0 - v) / 255.0
    return p < free_thresh


def resample(free_px: np.ndarray, block: int) -> np.ndarray:
    """Blocked cells: a block of ``block`` x ``block`` pixels is free only if all its pixels are."""
    rows, cols = free_px.shape[0] // block, free_px.shape[1] // block
    cut = free_px[: rows * block, : cols * block]
    free = cut.reshape(rows, block, cols, block).all(axis=(1, 3))
    return ~free


def load_ros(path: str | Path, robot_diameter: float | None = None) -> FloorPlan:
    """Load a map_server YAML and its image, resampled to cells for a robot of ``robot_diameter`` metres
    (``cell_size_for``: the body plus its clearance)."""
    source = str(path)
    text = read_map_text(path, "YAML")
    meta = _meta(text, source)
    diameter = DEFAULT_ROBOT_DIAMETER if robot_diameter is None else float(robot_diameter)
    if not diameter > 0:
        raise MapError(source, f"robot diameter must be positive, got {diameter}")
    resolution = float(meta["resolution"])  # type: ignore[arg-type]
    block = int(round(cell_size_for(diameter) / resolution))
    if block < 1:
        # the smallest diameter this map takes: cells of one pixel (said, so the user need not work it out)
        raise MapError(source, f"robot diameter {diameter} gives cells smaller than one pixel ({resolution} m): "
                               f"use --robot-diameter {robot_diameter_for(resolution):g} or more (cells of one pixel)")
    image_path = Path(str(meta["image"]))
    if not image_path.is_absolute():
        image_path = Path(path).parent / image_path
    if image_path.is_dir():  # before: "not found", for a path that is there
        raise MapError(source, f"image {str(image_path)!r} is a directory, not an image file")
    if not image_path.is_file():
        raise MapError(source, f"image {str(image_path)!r} not found")
    pixels, opaque = read_image(image_path, source)
    if pixels.shape[0] < block or pixels.shape[1] < block:
        # the largest diameter that fits, said (before: only the block, of 2e299 digits at a resolution of 1e-300)
        fits = robot_diameter_for(min(pixels.shape[:2]) * resolution)
        raise MapError(str(image_path), f"image {pixels.shape[1]} x {pixels.shape[0]} px is smaller than one cell "
                       f"of {float(block):g} x {float(block):g} px ({block * resolution:g} m at {resolution:g} m a "
                       f"pixel): use --robot-diameter {fits:g} or less")
    free_px = occupancy_free(pixels, bool(meta["negate"]), float(meta["occupied_thresh"]),  # type: ignore[arg-type]
                             float(meta["free_thresh"]))  # type: ignore[arg-type]
    if meta["mode"] == "scale" and opaque is not None:
        free_px &= opaque  # scale: a pixel that is not opaque is unknown (Nav2's map_server)
    blocked = resample(free_px, block)
    if blocked.all():
        raise MapError(source, "map has no free cell at this robot diameter")
    note = diameter_note(diameter, resolution, block)
    return FloorPlan(name=Path(path).stem, blocked=blocked, cell_size=block * resolution, source=source,
                     notes=(note,) if note else ())
