"""ASCII floor plans: parsing, starts, and every bad-input case (MapError via the API)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import MAPS

from misc_world.floorplan import MapError, load, parse_ascii, to_ascii


def test_parse_marks_blocked_free_and_starts():
    plan = parse_ascii("#..\n.1#\n2..\n", source="t.txt")
    assert plan.rows == 3 and plan.cols == 3
    assert plan.cell_size == 20.0
    assert plan.blocked.tolist() == [[True, False, False], [False, False, True], [False, False, False]]
    assert plan.starts == {"1": (1, 1), "2": (2, 0)}
    assert plan.geometry is None and plan.edge_blocked == frozenset()


def test_load_file_with_robot_diameter_and_crlf(tmp_path):
    path = tmp_path / "m.txt"
    path.write_bytes(b"1..\r\n.#.\r\n\r\n")
    plan = load(str(path), robot_diameter=0.45)  # cells of the body plus its clearance
    assert plan.cell_size == pytest.approx(0.5)
    assert plan.blocked.sum() == 1
    assert plan.name == "m"


def test_shipped_map_round_trips_through_to_ascii():
    plan = load(str(MAPS / "rooms.txt"))
    assert to_ascii(plan) == (MAPS / "rooms.txt").read_text().rstrip("\n")
    assert plan.starts == {"1": (1, 1), "2": (4, 8)}


def test_outside_is_blocked():
    plan = parse_ascii("..\n..")
    assert not plan.is_free((-1, 0)) and not plan.is_free((0, 2)) and plan.is_free((1, 1))
    assert not plan.can_move((0, 0), (-1, 0))


@pytest.mark.parametrize(
    ("text", "where", "words"),
    [
        ("...\n..\n...\n", "t.txt:2:3:", "ragged"),
        ("...\n.x.\n", "t.txt:2:2:", "unknown character 'x'"),
        ("...\n. .\n", "t.txt:2:2:", "unknown character ' '"),
        ("..0\n", "t.txt:1:3:", "unknown character '0'"),
        ("", "t.txt:", "empty"),
        ("\n\n  \n", "t.txt:", "empty"),
        ("1..\n..1\n", "t.txt:2:3:", "duplicate start 1"),
        ("###\n###\n", "t.txt:", "no free cell"),
        ("...\n\n...\n", "t.txt:2:1:", "ragged"),
    ],
)
def test_bad_ascii_raises_one_line_map_error(text, where, words):
    with pytest.raises(MapError) as info:
        parse_ascii(text, source="t.txt")
    msg = str(info.value)
    assert msg.startswith(where), msg
    assert words in msg
    assert "\n" not in msg


def test_bad_ascii_files(tmp_path):
    (tmp_path / "empty.txt").write_text("")
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00#")
    for name, words in (("empty.txt", "empty"), ("bin.txt", "not a text file"), ("missing.txt", "no such")):
        with pytest.raises(MapError, match=words) as info:
            load(str(tmp_path / name))
        assert str(info.value).startswith(str(tmp_path / name))


def test_directory_and_unknown_extension(tmp_path):
    with pytest.raises(MapError, match="directory"):
        load(str(tmp_path / ".." / tmp_path.name))
    (tmp_path / "m.csv").write_text("1,2")
    with pytest.raises(MapError, match="unknown map file type"):
        load(str(tmp_path / "m.csv"))
    with pytest.raises(MapError, match="robot diameter"):
        load("open", robot_diameter=0)


def test_blocked_dtype_is_bool():
    plan = parse_ascii("1.\n#.")
    assert plan.blocked.dtype == np.bool_
