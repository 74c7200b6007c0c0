"""ROS map_server maps: YAML by hand, PGM P5/P2 by hand, PNG via Pillow, resampling, bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import MAPS
from PIL import Image

from misc_world.floorplan import MapError, load
from misc_world.floorplan.ros import occupancy_free, parse_yaml, read_pgm, resample

EXPECTED = [[False, True, False, False], [False, False, False, False], [False, False, False, True]]
TURTLEBOT = Path(__file__).resolve().parents[1] / "maps" / "turtlebot3_world.yaml"  # (tests/maps/README.md)

YAML = ("image: {image}\nresolution: 0.05\norigin: [-0.4, -0.3, 0.0]\nnegate: {negate}\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")


def write_map(tmp_path: Path, pixels: np.ndarray, image: str = "m.pgm", negate: int = 0,
              yaml_text: str | None = None) -> Path:
    if image.endswith(".pgm"):
        h, w = pixels.shape
        (tmp_path / image).write_bytes(b"P5\n%d %d\n255\n" % (w, h) + pixels.astype(np.uint8).tobytes())
    elif image.endswith(".png"):
        Image.fromarray(pixels.astype(np.uint8), "L").save(tmp_path / image)
    path = tmp_path / "m.yaml"
    path.write_text(yaml_text if yaml_text is not None else YAML.format(image=image, negate=negate))
    return path


@pytest.mark.parametrize("name", ["tiny.yaml", "tiny_p2.yaml", "tiny_png.yaml"])
def test_shipped_maps_resample_to_robot_cells(name):
    plan = load(str(MAPS / name))
    assert plan.cell_size == pytest.approx(0.2)
    assert plan.blocked.tolist() == EXPECTED  # partial right column and bottom row dropped
    assert plan.geometry is None


def test_robot_diameter_sets_block_size():
    plan = load(str(MAPS / "tiny.yaml"), robot_diameter=0.09)  # cells of 0.1: 2-pixel blocks
    assert (plan.rows, plan.cols) == (6, 8)
    assert plan.cell_size == pytest.approx(0.1)
    assert plan.blocked[0, 2] and plan.blocked[5, 6] and plan.blocked.sum() == 2
    plan = load(str(MAPS / "tiny.yaml"), robot_diameter=0.198)  # cells of 0.22: round(4.4) = 4 pixels
    assert plan.blocked.tolist() == EXPECTED


def test_occupancy_rule_and_negate():
    v = np.array([[0, 100, 205, 254, 255]])
    assert occupancy_free(v, False, 0.65, 0.196).tolist() == [[False, False, False, True, True]]
    assert occupancy_free(v, True, 0.65, 0.196).tolist() == [[True, False, False, False, False]]


def test_negate_inverts(tmp_path):
    px = np.full((8, 8), 0, np.uint8)
    px[0:4, 0:4] = 254
    plan = load(str(write_map(tmp_path, px, negate=1)))
    assert plan.blocked.tolist() == [[True, False], [False, False]]


def test_a_cell_is_free_only_if_all_pixels_are():
    free = np.ones((8, 8), bool)
    free[7, 7] = False
    assert resample(free, 4).tolist() == [[False, False], [False, True]]


def test_pgm_p5_16_bit_and_p2_comments():
    data = b"P5\n2 1\n65535\n" + np.array([0, 65535], ">u2").tobytes()
    assert read_pgm(data, "x").tolist() == [[0, 255]]
    data = b"P2\n# c\n3 1 # c2\n15\n0 15\n 5\n"
    assert read_pgm(data, "x").tolist() == [[0, 255, 85]]


def test_yaml_parser_comments_quotes_and_lines():
    meta = parse_yaml("# head\nimage: 'a b.pgm'  # c\n\nresolution: 0.05\n", "y")
    assert meta["image"] == ("'a b.pgm'", 2)
    assert meta["resolution"] == ("0.05", 4)


def test_yaml_origin_as_a_block_list(tmp_path):
    # yaml.dump's default style; before: "m.yaml:4: not a 'key: value' line: '- -0.4'"
    meta = parse_yaml("image: a.pgm\norigin:\n- -0.4\n  - -0.3  # y\n-\t0.0\nnegate: 0\n", "y")
    assert meta["origin"] == ("[-0.4, -0.3, 0.0]", 2) and meta["negate"] == ("0", 6)
    block = YAML.format(image="m.pgm", negate=0).replace("origin: [-0.4, -0.3, 0.0]", "origin:\n- -0.4\n- -0.3\n- 0.0")
    path = write_map(tmp_path, np.full((4, 4), 254), yaml_text=block)
    assert load(str(path)).blocked.tolist() == [[False]]
    with pytest.raises(MapError, match="not a 'key: value' line"):
        parse_yaml("image: a.pgm\n- 1\n", "y")  # a list item under a key that has a value


def test_image_path_with_spaces_and_quotes(tmp_path):
    px = np.full((4, 4), 254, np.uint8)
    write_map(tmp_path, px, image="my map.pgm")
    (tmp_path / "m.yaml").write_text(YAML.format(image='"my map.pgm"', negate=0))
    assert load(str(tmp_path / "m.yaml")).blocked.tolist() == [[False]]


def test_turtlebot3_world_is_96_by_96():
    plan = load(str(TURTLEBOT))
    assert (plan.rows, plan.cols) == (96, 96)
    assert 300 < (~plan.blocked).sum() < 1000


def _missing_key(key: str) -> str:
    return "".join(line + "\n" for line in YAML.format(image="m.pgm", negate=0).splitlines()
                   if not line.startswith(key))


@pytest.mark.parametrize(
    ("yaml_text", "words", "line"),
    [
        (_missing_key("resolution"), "missing key 'resolution'", None),
        (_missing_key("image"), "missing key 'image'", None),
        (_missing_key("free_thresh"), "missing key 'free_thresh'", None),
        (_missing_key("negate"), "missing key 'negate'", None),
        (_missing_key("origin"), "missing key 'origin'", None),
        (YAML.format(image="m.pgm", negate=0).replace("0.05", "abc"), "resolution must be a number", 2),
        (YAML.format(image="m.pgm", negate=0).replace("0.05", "-1"), "resolution must be positive", 2),
        (YAML.format(image="m.pgm", negate=0).replace("[-0.4, -0.3, 0.0]", "oops"), "origin", 3),
        (YAML.format(image="m.pgm", negate=0).replace("negate: 0", "negate: 7"), "negate", 4),
        (YAML.format(image="m.pgm", negate=0).replace("0.65", "1.5"), "occupied_thresh", 5),
        (YAML.format(image="m.pgm", negate=0) + "just words\n", "key: value", 7),
        (YAML.format(image="m.pgm", negate=0) + "colour: red\n", "unknown key 'colour'", 7),
        (YAML.format(image="m.pgm", negate=0) + "negate: 1\n", "duplicate key", 7),
        # before: any mode was taken and read as trinary (raw's pixel values are occupancy percentages:
        # a raw map's free 0s became walls, its 100s free floor)
        (YAML.format(image="m.pgm", negate=0) + "mode: raw\n", "mode raw .* not supported", 7),
        (YAML.format(image="m.pgm", negate=0) + "mode: trinarie\n", "mode must be trinary or scale", 7),
    ],
)
def test_bad_yaml(tmp_path, yaml_text, words, line):
    path = write_map(tmp_path, np.full((8, 8), 254), yaml_text=yaml_text)
    with pytest.raises(MapError, match=words) as info:
        load(str(path))
    prefix = f"{path}:{line}:" if line else f"{path}:"
    assert str(info.value).startswith(prefix), str(info.value)


def test_missing_image(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text(YAML.format(image="nowhere.pgm", negate=0))
    with pytest.raises(MapError, match="not found"):
        load(str(path))
    (tmp_path / "img").mkdir()  # before: "image '.../img' not found", a path that is there
    path.write_text(YAML.format(image="img", negate=0))
    with pytest.raises(MapError, match=r"image '.*img' is a directory, not an image file"):
        load(str(path))


def test_non_image_files(tmp_path):
    for image, content in (("m.pgm", b"this is not an image"), ("m.png", b"\x89PNG garbage")):
        (tmp_path / image).write_bytes(content)
        path = tmp_path / "m.yaml"
        path.write_text(YAML.format(image=image, negate=0))
        with pytest.raises(MapError, match="image|PGM"):
            load(str(path))


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (b"P5\n4 4\n255\n" + b"\x00" * 3, "truncated"),
        (b"P5\n4 4", "truncated"),
        (b"P2\n2 2\n255\n1 2 3\n", "truncated"),
        (b"P2\n2 1\n255\n1 x\n", "bad ASCII PGM"),
        (b"P2\n2 1\n10\n1 11\n", "above maxval"),
        (b"P5\n-4 4\n255\n", "bad PGM header"),
        (b"P5\nfour 4\n255\n", "integers"),
    ],
)
def test_bad_pgm(tmp_path, data, words):
    (tmp_path / "m.pgm").write_bytes(data)
    path = tmp_path / "m.yaml"
    path.write_text(YAML.format(image="m.pgm", negate=0))
    with pytest.raises(MapError, match=words):
        load(str(path))


def test_unreadable_image_is_a_directory(tmp_path):
    (tmp_path / "m.pgm").mkdir()
    path = tmp_path / "m.yaml"
    path.write_text(YAML.format(image="m.pgm", negate=0))
    with pytest.raises(MapError):
        load(str(path))


def test_no_free_cell_and_too_small(tmp_path):
    with pytest.raises(MapError, match="no free cell"):
        load(str(write_map(tmp_path, np.zeros((8, 8)))))
    with pytest.raises(MapError, match="smaller than one cell") as info:
        load(str(write_map(tmp_path, np.full((3, 3), 254))))
    # QA round 7, before: 'smaller than one cell of 4 x 4 px' and no diameter that fits; at a resolution of
    # 1e-300 the block was written out in 300 digits
    assert str(info.value).endswith("image 3 x 3 px is smaller than one cell of 4 x 4 px (0.2 m at 0.05 m a pixel): "
                                    "use --robot-diameter 0.135 or less"), info.value
    assert load(str(write_map(tmp_path, np.full((3, 3), 254))), robot_diameter=0.135).rows == 1
    tiny = write_map(tmp_path, np.full((3, 3), 254))
    tiny.write_text(tiny.read_text().replace("resolution: 0.05", "resolution: 1e-300"))
    with pytest.raises(MapError, match=r"one cell of 2e\+299 x 2e\+299 px \(0.2 m at 1e-300 m a pixel\): use "
                                       r"--robot-diameter 2.7e-300 or less$"):
        load(str(tiny))
    with pytest.raises(MapError, match="smaller than one pixel") as info:
        load(str(write_map(tmp_path, np.full((8, 8), 254))), robot_diameter=0.01)
    # before: no word of a diameter that works; the one said (cells of one pixel, 0.05 m) loads
    assert "use --robot-diameter 0.045 or more" in str(info.value), info.value
    assert load(str(write_map(tmp_path, np.full((8, 8), 254))), robot_diameter=0.045).cell_size == pytest.approx(0.05)


def test_colour_png_is_averaged(tmp_path):
    rgb = np.zeros((4, 8, 3), np.uint8)
    rgb[:, :4] = 254
    Image.fromarray(rgb, "RGB").save(tmp_path / "c.png")
    path = tmp_path / "m.yaml"
    path.write_text(YAML.format(image="c.png", negate=0))
    assert load(str(path)).blocked.tolist() == [[False, True]]


def test_yaml_found_relative_to_its_own_directory(tmp_path, monkeypatch):
    for f in ("tiny.yaml", "tiny.pgm"):
        shutil.copy(MAPS / f, tmp_path / f)
    monkeypatch.chdir("/")
    assert load(str(tmp_path / "tiny.yaml")).blocked.tolist() == EXPECTED


def test_yaml_with_a_byte_order_mark(tmp_path):
    # Notepad's UTF-8 BOM: "m.yaml:1: not a 'key: value' line: '\ufeffimage: tiny.pgm'" before (ASCII maps took it)
    shutil.copy(MAPS / "tiny.pgm", tmp_path / "tiny.pgm")
    (tmp_path / "m.yaml").write_bytes(b"\xef\xbb\xbf" + (MAPS / "tiny.yaml").read_bytes())
    assert load(str(tmp_path / "m.yaml")).blocked.tolist() == EXPECTED


def test_mode_scale_makes_transparent_pixels_unknown(tmp_path):
    # Nav2's map_server, scale mode: a pixel that is not opaque is unknown (blocked here); trinary ignores
    # alpha.  Before: alpha was dropped in every mode, so transparent white pixels were free floor
    rgba = np.full((4, 8, 4), 254, np.uint8)
    rgba[:, :, 3] = 255
    rgba[:, 4:, 3] = 0  # the right cell transparent, its colour white
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    path = tmp_path / "m.yaml"
    for mode, expected in (("", [[False, False]]), ("mode: trinary\n", [[False, False]]),
                           ("mode: scale\n", [[False, True]]), ("mode: 'Scale'\n", [[False, True]])):
        path.write_text(YAML.format(image="a.png", negate=0) + mode)
        assert load(str(path)).blocked.tolist() == expected, mode


def test_a_coarse_map_notes_that_the_simulated_robot_is_not_the_one_asked_for(tmp_path):
    """Cells are whole pixels: at 0.15 m a pixel, the default 0.18 m robot gets cells of one pixel and a
    0.135 m body.  The plan says so (misc-sim, misc-world run and show print it); at the body's own
    diameter, or on a 0.05 m map, there is nothing to say."""
    from misc_world.node.cli import show_text

    pixels = np.full((20, 30), 254)
    pixels[0, :] = pixels[-1, :] = pixels[:, 0] = pixels[:, -1] = 0
    path = write_map(tmp_path, pixels, yaml_text=YAML.format(image="m.pgm", negate=0).replace("0.05", "0.15"))
    plan = load(str(path))
    assert plan.cell_size == pytest.approx(0.15)
    assert len(plan.notes) == 1 and "0.135 m across, smaller than the 0.18 m asked for" in plan.notes[0]
    assert "--robot-diameter 0.135" in plan.notes[0]
    assert load(str(path), robot_diameter=0.135).notes == ()
    assert load(str(path), robot_diameter=0.3).notes[0].startswith("cells are whole pixels (2 px")
    assert load(str(MAPS / "tiny.yaml")).notes == ()  # 0.05 m pixels: 4-pixel cells, the 0.18 m body
    assert show_text(str(path)).splitlines()[-1] == "note:       " + plan.notes[0]


def test_a_door_wider_than_the_robot_but_off_the_cell_grid_is_said_to_be_so(tmp_path, capsys):
    """A hand-made two-room map (QA, session 11): the door is 4 px = 0.2 m, wider than the 0.18 m robot,
    but starts 2 px into a 4 px cell, so no cell lies in it and the second room is not coverable.  The
    note said 'a door narrower than the robot', which this door is not; it now names the other cause."""
    from misc_world.node.cli import main

    px = np.full((20, 36), 254, dtype=np.uint8)
    px[:, 16:20] = 0  # the wall between the rooms: cell column 4
    px[10:14, 16:20] = 254  # the door: pixel rows 10-13, half in cell row 2, half in row 3
    Image.fromarray(px).save(tmp_path / "rooms.png")
    (tmp_path / "rooms.yaml").write_text("image: rooms.png\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                                         "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    plan = load(str(tmp_path / "rooms.yaml"))
    assert plan.blocked[:, 4].all() and plan.robot_diameter < 4 * 0.05  # the door is wider than the robot
    assert main(["show", str(tmp_path / "rooms.yaml"), "--robots", "1"]) == 0
    note = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("note:"))
    assert "20 of the 40 free cells lie where no robot can drive" in note
    assert "narrower than two cells and not lined up with them" in note
