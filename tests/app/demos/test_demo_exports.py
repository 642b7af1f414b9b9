"""``make demo`` (``rigcal demo``) leaves the exports the README promises in ``results/``: the
OpenCV, ROS and Kalibr files, each readable back by ``rigcal export``, and says where they are."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rigcal.app.cli import main
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.io.formats import read_any


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, dict]:
    """A small demo session, run twice over its output: once for the printed text, once (in a
    second folder) for ``--json``."""
    import contextlib
    import io

    root = tmp_path_factory.mktemp("demo-exports")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["demo", "--out", str(root / "text"), "--poses", "5", "--no-progress"]) == 0
    text = buf.getvalue()
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["demo", "--out", str(root / "json"), "--poses", "5", "--json"]) == 0
    return root / "text", text, json.loads(buf.getvalue().strip().splitlines()[-1])


def test_the_demo_writes_opencv_ros_and_kalibr_into_results(demo: tuple[Path, str, dict]) -> None:
    out, _, _ = demo
    results = out / "results"
    assert (results / "calibration.opencv.yml").is_file()
    assert sorted(p.name for p in (results / "calibration.ros").iterdir()) == ["cam0.yaml", "cam1.yaml"]
    assert (results / "calibration.kalibr.yaml").is_file()


def test_the_demo_says_where_each_export_went(demo: tuple[Path, str, dict]) -> None:
    out, text, _ = demo
    results = out / "results"
    assert f"export OpenCV: {results / 'calibration.opencv.yml'}" in text
    assert f"export ROS: {results / 'calibration.ros' / 'cam0.yaml'}, {results / 'calibration.ros' / 'cam1.yaml'}" \
        in text
    assert f"export Kalibr: {results / 'calibration.kalibr.yaml'}" in text
    assert "not written" not in text


def test_json_lists_the_exports(demo: tuple[Path, str, dict]) -> None:
    _, _, summary = demo
    exports = summary["exports"]
    assert set(exports) == {"opencv", "ros", "kalibr"}
    for fmt, e in exports.items():
        assert "error" not in e, (fmt, e)
        assert all(Path(p).is_file() for p in e["written"])


@pytest.mark.parametrize("name", ["calibration.opencv.yml", "calibration.ros", "calibration.kalibr.yaml"])
def test_each_export_reads_back_with_both_cameras(demo: tuple[Path, str, dict], name: str) -> None:
    out, _, _ = demo
    cal = read_calibration(out / "results" / "calibration.yaml")
    back, _ = read_any(out / "results" / name, image_size=cal.cameras["cam0"].model.image_size)
    assert sorted(back.cameras) == ["cam0", "cam1"]
    assert back.baseline_m == pytest.approx(cal.baseline_m, rel=1e-6)
    fx = cal.cameras["cam0"].model.params_dict()["fx"]
    assert np.isclose(back.cameras["cam0"].model.params_dict()["fx"], fx, rtol=1e-3)


def test_the_exports_are_where_rigcal_export_puts_them_by_default(demo: tuple[Path, str, dict]) -> None:
    from rigcal.calib.io.formats import default_output

    out, _, summary = demo
    for fmt in ("opencv", "ros", "kalibr"):
        cal_path = Path(summary["calibration"])
        assert Path(summary["exports"][fmt]["path"]) == default_output(cal_path, fmt, 2)


def test_an_approximate_kalibr_export_passes_over_a_model_that_loses_rays(demo: tuple[Path, str, dict],
                                                                          tmp_path: Path,
                                                                          capsys: pytest.CaptureFixture[str]
                                                                          ) -> None:
    """radtan is the closest Kalibr model to the demo's lenses; a fisheye refit that loses a ray
    must not stop the export."""
    out, _, _ = demo
    capsys.readouterr()
    assert main(["export", str(out / "results" / "calibration.yaml"), "--format", "kalibr", "--approximate",
                 "--out", str(tmp_path / "camchain.yaml"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {c["kind"] for c in summary["cameras"].values()} <= {"radtan", "equidistant"}
    assert (tmp_path / "camchain.yaml").is_file()
