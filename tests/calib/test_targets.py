"""Targets: YAML and short forms, board-frame geometry against OpenCV and Kalibr, exact textures,
and the refusal of targets that cannot be right."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml

from rigcal.calib.errors import FileFormatError, TargetSpecError
from rigcal.calib.targets import (
    AprilGridTarget,
    CharucoTarget,
    ChessboardTarget,
    Target,
    load_target,
    rasterise,
)

SPECS = [
    "chessboard:10x7:0.03",
    "charuco:11x8:0.03:0.022:DICT_5X5_100",
    "charuco:5x4:0.04:0.03:DICT_4X4_50:legacy",
    "circles:4x11:0.02",
    "circles-asymmetric:4x11:0.02:0.008",
    "aprilgrid:6x6:0.088:0.3",
]


@pytest.mark.parametrize("spec", SPECS)
def test_short_form_and_yaml_round_trip(spec, tmp_path):
    t = load_target(spec)
    assert load_target(t.short_form()) == t
    path = tmp_path / "target.yaml"
    path.write_text(yaml.safe_dump(t.to_dict()))
    assert load_target(path) == t
    assert load_target(str(path)) == t
    assert Target.from_dict(t.to_dict()) == t
    assert load_target(t.to_dict()) == t
    ids, p = t.corners()
    assert ids.dtype == np.int64 and p.shape == (t.n_points, 3) and p.dtype == np.float64
    np.testing.assert_array_equal(ids, np.arange(t.n_points))
    assert np.all(p[:, 2] == 0)
    w, h = t.size_m()
    assert p[:, 0].min() > 0 and p[:, 0].max() < w and p[:, 1].min() > 0 and p[:, 1].max() < h


def test_yaml_of_the_design_notes():
    t = Target.from_dict(
        {"type": "charuco", "squares": [11, 8], "square": 0.030, "marker": 0.022,
         "dictionary": "DICT_5X5_100", "legacy": False}
    )
    assert isinstance(t, CharucoTarget) and t.squares == (11, 8) and t.marker == 0.022
    assert t.describe() == "ChArUco 11x8 squares, square 30 mm, marker 22 mm, DICT_5X5_100"
    assert t.size_m() == pytest.approx((0.33, 0.24))


def test_chessboard_counts_squares():
    t = load_target("chessboard:10x7:0.030")
    assert isinstance(t, ChessboardTarget) and t.inner == (9, 6) and t.n_points == 54
    ids, p = t.corners()
    np.testing.assert_allclose(p[0], [0.03, 0.03, 0])
    np.testing.assert_allclose(p[8], [0.27, 0.03, 0])  # end of the first row: row-major
    np.testing.assert_allclose(p[53], [0.27, 0.18, 0])
    assert "9x6 inner corners" in t.describe()


@pytest.mark.parametrize("legacy", [False, True])
def test_charuco_corners_are_opencvs(legacy):
    t = CharucoTarget(squares=(7, 6), square=0.025, marker=0.018, dictionary="DICT_6X6_250", legacy=legacy)
    np.testing.assert_allclose(t.corners()[1], t.board().getChessboardCorners(), atol=1e-7)
    assert t.board().getLegacyPattern() is legacy


@pytest.mark.parametrize("legacy", [False, True])
def test_charuco_texture_is_pixel_identical_to_opencv(legacy):
    # 100 px squares and 10 px marker cells: here OpenCV's generateImage is exact, and so are we
    t = CharucoTarget(squares=(5, 4), square=0.03, marker=0.021, dictionary="DICT_5X5_100", legacy=legacy)
    ref = t.board().generateImage((500, 400), marginSize=0, borderBits=1)
    tex = t.texture(100 / 0.03, margin_m=0.0)
    np.testing.assert_array_equal(tex.image, ref)


def test_legacy_layout_differs_for_even_rows():
    a = CharucoTarget(squares=(5, 4), square=0.03, marker=0.021).texture(1000, 0).image
    b = CharucoTarget(squares=(5, 4), square=0.03, marker=0.021, legacy=True).texture(1000, 0).image
    assert a[15, 15] != b[15, 15]  # the top-left square swaps colour


def test_texture_geometry_and_area_coverage():
    t = load_target("chessboard:4x3:0.01")
    ppm, margin = 1234.5, 0.0037
    tex = t.texture(ppm, margin)
    assert tex.image.shape == (int(np.ceil((0.03 + 2 * margin) * ppm)), int(np.ceil((0.04 + 2 * margin) * ppm)))
    # the ink of a pixel is its area covered by black: the total is the black area exactly
    ink = (255.0 - tex.image.astype(float)) / 255.0
    assert ink.sum() / ppm**2 == pytest.approx(6 * 0.01**2, rel=2e-3)
    # the left edge of the top-left black square cuts pixel columns at its exact position
    u_edge = tex.board_to_px(np.array([[0.0, 0.005]]))[0]
    col = int(np.floor(u_edge[0] + 0.5))
    expected_fraction = (col + 0.5) - u_edge[0]
    assert ink[int(u_edge[1]), col] == pytest.approx(expected_fraction, abs=1 / 255)


def test_disc_coverage_area():
    from rigcal.calib.targets import BoardShapes

    shapes = BoardShapes(rects=np.zeros((0, 4)), discs=np.array([[0.0103, 0.0097, 0.0071]]))
    ink = rasterise(shapes, (200, 200), 5000.0, np.array([10.2, 13.7]))
    assert ink.sum() == pytest.approx(np.pi * (0.0071 * 5000) ** 2, rel=1e-3)
    v, u = np.mgrid[0:200, 0:200]
    assert (ink * u).sum() / ink.sum() == pytest.approx(10.2 + 0.0103 * 5000, abs=5e-3)
    assert (ink * v).sum() / ink.sum() == pytest.approx(13.7 + 0.0097 * 5000, abs=5e-3)


def test_asymmetric_grid_follows_opencv_object_points():
    t = load_target("circles-asymmetric:4x11:0.02")
    s = 0.02
    ref = [((2 * j + i % 2) * s, i * s) for i in range(11) for j in range(4)]  # OpenCV's sample
    np.testing.assert_allclose(t.corners()[1][:, :2], np.array(ref) + s / 2)
    assert t.size_m() == pytest.approx((8 * s, 11 * s))


def test_aprilgrid_matches_kalibr_layout():
    t = AprilGridTarget(tagCols=3, tagRows=2, tagSize=0.05, tagSpacing=0.3)
    gap, pitch = 0.015, 0.065
    w, h = t.size_m()
    assert (w, h) == pytest.approx((3 * 0.05 + 4 * gap, 2 * 0.05 + 3 * gap))
    # Kalibr's grid points: x right, y up from the bottom-left corner of tag 0, row-major upwards
    ids, p = t.corners()
    kalibr = []
    for r in range(4):
        for c in range(6):
            kalibr.append(((c // 2) * pitch + (c % 2) * 0.05, (r // 2) * pitch + (r % 2) * 0.05))
    kalibr = np.array(kalibr)
    mine = np.column_stack([kalibr[:, 0] + gap, h - gap - kalibr[:, 1]])
    # the same physical points, our ids being row-major from the top
    d = np.linalg.norm(p[:, None, :2] - mine[None], axis=-1)
    assert np.all(d.min(axis=1) < 1e-12)
    # tag 0 sits at the bottom left; its corners TL, TR, BR, BL
    np.testing.assert_array_equal(t.tag_corner_ids(np.array([0]))[0], [12, 13, 19, 18])
    np.testing.assert_allclose(t.tag_origin(np.array(0)), [gap, gap + pitch])


def test_aprilgrid_tag_prints_kalibrs_code():
    # Kalibr's 36h11 code of tag 0, drawn with the most significant bit at the top left, set = white
    code = 0xD5D628584
    t = AprilGridTarget(tagCols=1, tagRows=1, tagSize=0.1, tagSpacing=0.2)
    tex = t.texture(1000.0, margin_m=0.0)
    bit = 0.01
    x0, y0 = t.tag_origin(np.array(0))
    for i in range(6):
        for j in range(6):
            centre = np.array([[x0 + (2 + j + 0.5) * bit, y0 + (2 + i + 0.5) * bit]])
            u, v = np.rint(tex.board_to_px(centre)[0]).astype(int)
            white = tex.image[v, u] > 127
            assert white == bool((code >> (35 - 6 * i - j)) & 1), (i, j)
    # two-bit black border and black corner squares
    u, v = np.rint(tex.board_to_px(np.array([[x0 + 1.5 * bit, y0 + 5 * bit]]))[0]).astype(int)
    assert tex.image[v, u] == 0
    assert tex.image[5, 5] == 0


def test_kalibr_yaml_files(tmp_path):
    path = tmp_path / "april_6x6.yaml"
    path.write_text(
        "target_type: 'aprilgrid' #gridtype\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n"
    )
    t = load_target(path)
    assert t == AprilGridTarget(tagCols=6, tagRows=6, tagSize=0.088, tagSpacing=0.3)
    assert t.to_kalibr()["target_type"] == "aprilgrid"
    path.write_text(
        "target_type: 'checkerboard'\ntargetCols: 6\ntargetRows: 7\nrowSpacingMeters: 0.06\ncolSpacingMeters: 0.06\n"
    )
    assert load_target(path) == ChessboardTarget(squares=(7, 8), square=0.06)


BAD = [
    ({"type": "charuco", "squares": [5, 4], "square": 0.03, "marker": 0.03}, "marker"),
    ({"type": "charuco", "squares": [5, 4], "square": 0.03, "marker": 0.02, "dictionary": "DICT_9X9_1"}, "dictionary"),
    ({"type": "charuco", "squares": [15, 15], "square": 0.03, "marker": 0.02, "dictionary": "DICT_4X4_50"},
     "needs 112"),
    ({"type": "chessboard", "squares": [10, 7], "square": "0.03"}, "square must be a number"),
    ({"type": "chessboard", "squares": [10, 7], "square": -0.03}, "square must be a positive length"),
    ({"type": "chessboard", "squares": [10, 7], "square": 30}, "metres"),
    ({"type": "chessboard", "squares": [10, "7"], "square": 0.03}, r"squares\[1\]"),
    ({"type": "chessboard", "squares": [2, 7], "square": 0.03}, "chessboard:10x7"),
    ({"type": "charuco", "squares": [1, 7], "square": 0.03, "marker": 0.02}, "at least 2"),
    ({"type": "chessboard", "squares": [10, 7], "square": True}, "square must be a number"),
    ({"type": "chessboard", "squares": [10, 7]}, "needs square"),
    ({"type": "hexagons", "squares": [10, 7], "square": 0.03}, "unknown target type"),
    ({"type": "chessboard", "squares": [10, 7], "square": 0.03, "marker": 0.02}, "'marker'"),
    ({"type": "circles", "points": [4, 11], "spacing": 0.02, "diameter": 0.02}, "diameter"),
    ({"type": "aprilgrid", "tagCols": 6, "tagRows": 6, "tagSize": 0.088, "tagSpacing": 1.5}, "tagSpacing"),
    ({"type": "aprilgrid", "tagCols": 30, "tagRows": 30, "tagSize": 0.01, "tagSpacing": 0.3}, "587"),
    ({"type": "charuco", "squares": [5, 4], "square": 0.03, "marker": 0.02, "legacy": "no"}, "legacy"),
    ({"target_type": "circlegrid", "targetCols": 4}, "circlegrid"),
]


@pytest.mark.parametrize(("d", "words"), BAD)
def test_bad_targets_are_refused_naming_the_field(d, words):
    with pytest.raises(TargetSpecError, match=words):
        Target.from_dict(d)


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("chessboard:10x7", "expected chessboard:ACROSSxDOWN"),
        ("chessboard:10-7:0.03", "COUNTxCOUNT"),
        ("chessboard:10x7:abc", "'abc' is not a number"),
        ("charuco:11x8:0.03:0.04", "marker"),
        ("triangles:3x3:0.1", "unknown type"),
        ("aprilgrid:6x6:0.088", "TAGSPACING"),
    ],
)
def test_bad_short_forms(spec, words):
    with pytest.raises(TargetSpecError, match=words):
        load_target(spec)


def test_bad_files(tmp_path):
    with pytest.raises(FileFormatError, match="does not exist"):
        load_target(tmp_path / "missing.yaml")
    p = tmp_path / "list.yaml"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(TargetSpecError, match="mapping"):
        load_target(p)
    p.write_text("type: [unclosed\n")
    with pytest.raises(FileFormatError, match=r"line 2, column 1: not valid YAML \(while parsing a flow sequence"):
        load_target(p)


def test_texture_refuses_bad_scale():
    t = load_target("chessboard:10x7:0.03")
    with pytest.raises(TargetSpecError, match="px_per_m"):
        t.texture(-5.0)
    with pytest.raises(TargetSpecError, match="too large"):
        t.texture(1e6)


def test_texture_detected_by_opencv_at_its_own_coordinates():
    t = load_target("chessboard:10x7:0.03")
    tex = t.texture(2001.7, margin_m=0.02)
    # a little blur, as every lens gives: cornerSubPix is biased on perfectly sharp edges
    image = cv2.GaussianBlur(tex.image, (0, 0), 1.0)
    ok, q = cv2.findChessboardCorners(image, t.inner)
    assert ok
    q = cv2.cornerSubPix(image, q, (7, 7), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4))
    expected = tex.board_to_px(t.corners()[1])
    d = np.linalg.norm(q.reshape(-1, 2)[:, None] - expected[None], axis=-1).min(axis=1)
    assert np.median(d) < 0.05


def test_dictionary_by_opencv_number():
    # OpenCV's samples take -d=10 for DICT_6X6_250
    assert load_target("charuco:5x7:0.04:0.02:10:legacy").dictionary == "DICT_6X6_250"
    t = Target.from_dict({"type": "charuco", "squares": [5, 7], "square": 0.04, "marker": 0.02, "dictionary": 0})
    assert t.dictionary == "DICT_4X4_50"
    assert t.to_dict()["dictionary"] == "DICT_4X4_50"
    with pytest.raises(TargetSpecError, match="number 999"):
        load_target("charuco:5x7:0.04:0.02:999")
