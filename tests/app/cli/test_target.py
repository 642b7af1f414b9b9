"""``rigcal target``: writes the board and its YAML, reads Kalibr and OpenCV descriptions, refuses
what cannot be printed with exit 2 and the numbers."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml

from rigcal.app import cli
from rigcal.app.cli.commands import COMMANDS
from rigcal.calib.board_print import read_pdf
from rigcal.calib.detect import detect
from rigcal.calib.targets import AprilGridTarget, CharucoTarget, load_target


@pytest.fixture(autouse=True)
def _target_command(monkeypatch):
    # The command is reached through the real CLI, whether or not the registry lists it yet.
    monkeypatch.setitem(COMMANDS, "target", ("rigcal.app.cli.target", "write a printable calibration board"))


def _run(capsys, *argv):
    status = cli.main(["target", *map(str, argv)])
    out = capsys.readouterr()
    return status, out.out, out.err


def test_charuco_pdf_and_yaml(capsys, tmp_path):
    out = tmp_path / "board.pdf"
    status, stdout, _ = _run(capsys, "--json", "--type", "charuco", "--squares", "11x8", "--square", "0.02",
                             "--marker", "0.015", "--dictionary", "DICT_5X5_100", "--out", out)
    assert status == 0
    summary = json.loads(stdout)
    assert summary["ok"] and summary["landscape"] and summary["page_mm"] == [297.0, 210.0]
    assert summary["board_mm"] == pytest.approx([220.0, 160.0])
    # the YAML beside the board reads back as the same target
    t = load_target(tmp_path / "board.yaml")
    assert t == CharucoTarget(squares=(11, 8), square=0.02, marker=0.015, dictionary="DICT_5X5_100")
    v = read_pdf(out)
    assert v.size_mm == pytest.approx((297.0, 210.0), abs=0.01)
    side = v.rects[:, 2:] - v.rects[:, :2]
    squares = side[np.all(np.abs(side - 20.0) < 0.5, axis=1)]
    assert len(squares) == 44 and np.abs(squares - 20.0).max() < 0.01


def test_opencv_charuco_parameters_with_legacy_layout(capsys, tmp_path):
    # OpenCV's ChArUco samples name the dictionary by number: -d=10 is DICT_6X6_250
    out = tmp_path / "legacy.png"
    status, _, _ = _run(capsys, "--type", "charuco", "--squares", "5x4", "--square", "0.03", "--marker", "0.02",
                        "--dictionary", "10", "--legacy", "--out", out, "--dpi", "150")
    assert status == 0
    t = load_target(tmp_path / "legacy.yaml")
    assert t.dictionary == "DICT_6X6_250" and t.legacy
    image = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    d = detect(t, cv2.GaussianBlur(image, (0, 0), 0.8))
    assert len(d) == t.n_points
    # the same print read with the current layout finds fewer corners or none: the flag matters
    other = CharucoTarget(squares=(5, 4), square=0.03, marker=0.02, dictionary="DICT_6X6_250")
    assert len(detect(other, cv2.GaussianBlur(image, (0, 0), 0.8))) < t.n_points


def test_kalibr_target_yaml_prints_unchanged(capsys, tmp_path):
    kalibr = tmp_path / "april_6x6_80x80cm.yaml"
    kalibr.write_text("target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n")
    out = tmp_path / "april.svg"
    status, stdout, _ = _run(capsys, "--target", kalibr, "--out", out, "--page", "A0")
    assert status == 0 and "wrote" in stdout
    beside = yaml.safe_load((tmp_path / "april.yaml").read_text())
    assert beside == {"target_type": "aprilgrid", "tagCols": 6, "tagRows": 6, "tagSize": 0.088, "tagSpacing": 0.3}
    assert load_target(tmp_path / "april.yaml") == AprilGridTarget(6, 6, 0.088, 0.3)
    assert 'width="841mm" height="1189mm"' in out.read_text()


def test_circles_png_at_dpi(capsys, tmp_path):
    out = tmp_path / "circles.png"
    status, _, _ = _run(capsys, "--type", "circles-asymmetric", "--points", "4x11", "--spacing", "0.015",
                        "--out", out, "--dpi", "120")
    assert status == 0
    image = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (round(297 / 25.4 * 120), round(210 / 25.4 * 120))
    t = load_target(tmp_path / "circles.yaml")
    assert len(detect(t, cv2.GaussianBlur(image, (0, 0), 0.8))) == 44


def test_refusals_exit_2_with_numbers(capsys, tmp_path):
    status, stdout, err = _run(capsys, "--json", "--target", "chessboard:10x7:0.04", "--out", tmp_path / "b.pdf")
    assert status == 2
    assert json.loads(stdout)["error_type"] == "PrintLayoutError"
    assert "400.0 x 280.0 mm" in err and "A4 is 210 x 297 mm" in err and "--page A2" in err
    assert not (tmp_path / "b.pdf").exists() and not (tmp_path / "b.yaml").exists()

    status, _, err = _run(capsys, "--target", "chessboard:10x7:0.0003", "--out", tmp_path / "b.png", "--dpi", "150")
    assert status == 2 and "square of 0.300 mm, is 1.77 dots at 150 dpi" in err

    status, _, err = _run(capsys, "--type", "charuco", "--squares", "11x8", "--square", "0.02", "--out",
                          tmp_path / "b.pdf")
    assert status == 2 and "needs --marker" in err

    status, _, err = _run(capsys, "--target", "chessboard:10x7:0.02", "--out", tmp_path / "b.jpg")
    assert status == 2 and ".pdf, .svg or .png" in err

    status, _, err = _run(capsys, "--type", "chessboard", "--squares", "10by7", "--square", "0.02", "--out",
                          tmp_path / "b.pdf")
    assert status == 2 and "--squares must be COUNTxCOUNT" in err
