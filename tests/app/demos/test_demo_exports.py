"""``make demo`` (``rigcal demo``) leaves the exports the README promises in ``results/``: the
OpenCV and ROS files, each readable back by ``rigcal export``, and says where they are. Kalibr's
pinhole model has no k3: the closest one it holds is further from the demo's calibration than the
detector's noise, so that file is not left behind, and the printout says why and what to do."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rigcal.app.cli import main
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.io.formats import read_any


@pytest.fixture(scope="module")
def demo(stereo_demo_text, stereo_demo_json) -> tuple[Path, str, dict]:
    """The demo's session and printout, and (from a second run in its own folder) its ``--json``."""
    out, status, text = stereo_demo_text
    assert status == 0, text
    _, status, summary = stereo_demo_json
    assert status == 0, summary
    return out, text, summary


def test_the_demo_writes_opencv_and_ros_into_results_and_no_kalibr_file_far_from_the_calibration(
        demo: tuple[Path, str, dict]) -> None:
    out, _, _ = demo
    results = out / "results"
    assert (results / "calibration.opencv.yml").is_file()
    assert sorted(p.name for p in (results / "calibration.ros").iterdir()) == ["cam0.yaml", "cam1.yaml"]
    assert not (results / "calibration.kalibr.yaml").exists()


def test_the_demo_says_where_each_export_went(demo: tuple[Path, str, dict]) -> None:
    out, text, _ = demo
    results = out / "results"
    assert f"export OpenCV: {results / 'calibration.opencv.yml'}" in text
    assert f"export ROS: {results / 'calibration.ros' / 'cam0.yaml'}, {results / 'calibration.ros' / 'cam1.yaml'}" \
        in text
    kalibr = next(line for line in text.splitlines() if line.startswith("export Kalibr: "))
    assert kalibr.startswith("export Kalibr: not written: its closest model (") and "--model pinhole4" in kalibr


def test_json_lists_the_exports(demo: tuple[Path, str, dict]) -> None:
    _, _, summary = demo
    exports = summary["exports"]
    assert set(exports) == {"opencv", "ros", "kalibr"}
    for fmt in ("opencv", "ros"):
        assert "error" not in exports[fmt], (fmt, exports[fmt])
        assert exports[fmt]["max_px"] == 0.0 and all(Path(p).is_file() for p in exports[fmt]["written"])
    assert exports["kalibr"]["max_px"] > 0.1 and "not written" in exports["kalibr"]["error"]


def test_a_refit_within_the_limit_is_written_with_its_loss(demo: tuple[Path, str, dict], tmp_path: Path) -> None:
    from rigcal.app.demos.turntable import export_calibration

    out, _, _ = demo
    cal = read_calibration(out / "results" / "calibration.yaml")
    done = export_calibration(cal, tmp_path / "calibration.yaml", ("kalibr",), limit_px=1e6)
    assert done["kalibr"]["max_px"] > 0.1 and done["kalibr"]["refitted_to"]
    assert done["kalibr"]["written"] == [str(tmp_path / "calibration.kalibr.yaml")]
    assert (tmp_path / "calibration.kalibr.yaml").is_file()


@pytest.mark.parametrize("name", ["calibration.opencv.yml", "calibration.ros"])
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
    # a tolerance above the refit's loss (0.17 px on the demo's lenses): the export is accepted
    assert main(["export", str(out / "results" / "calibration.yaml"), "--format", "kalibr", "--approximate", "1",
                 "--out", str(tmp_path / "camchain.yaml"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {c["kind"] for c in summary["cameras"].values()} <= {"radtan", "equidistant"}
    assert (tmp_path / "camchain.yaml").is_file()
