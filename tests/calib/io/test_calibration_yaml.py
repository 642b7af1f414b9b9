"""calibration.yaml: the DESIGN.md shape, an exact round trip, and clear errors on malformed files."""

from __future__ import annotations

import os
import re
import struct

import numpy as np
import pytest
import yaml

from rigcal.calib.errors import FileFormatError
from rigcal.calib.io.atomic import OutputError
from rigcal.calib.io.calibration_yaml import (
    SolveRecord,
    calibration_from_dict,
    calibration_to_dict,
    read_calibration,
    set_solve_record,
    solve_record,
    write_calibration,
)
from rigcal.calib.models.tsai import TsaiModel


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def assert_same_calibration(a, b) -> None:
    """Equal to the last bit: every model parameter, matrix and statistic, and the extras."""
    assert a.method == b.method
    assert list(a.cameras) == list(b.cameras)
    for name in a.cameras:
        ca, cb = a.cameras[name], b.cameras[name]
        assert type(ca.model) is type(cb.model)
        assert ca.model.image_size == cb.model.image_size
        assert ca.model.param_names == cb.model.param_names
        assert ca.model.options() == cb.model.options()
        assert [_bits(x) for x in ca.model.params] == [_bits(x) for x in cb.model.params]
        assert ca.T_rig_cam.tobytes() == cb.T_rig_cam.tobytes()
        assert ca.sigma == cb.sigma
        assert _bits(ca.rms_px) == _bits(cb.rms_px)
    assert a.residuals == b.residuals
    assert len(a.views) == len(b.views)
    for va, vb in zip(a.views, b.views):
        assert va.name == vb.name and va.rms_px == vb.rms_px and va.points == vb.points
        assert va.T_rig_board.tobytes() == vb.T_rig_board.tobytes()
    assert a.outliers == b.outliers
    assert a.solve == b.solve
    assert a.extra.keys() == b.extra.keys()
    for k, v in a.extra.items():
        w = b.extra[k]
        if isinstance(v, np.ndarray):
            assert isinstance(w, np.ndarray) and w.dtype == v.dtype and w.tobytes() == v.tobytes()
        elif isinstance(v, float):
            assert _bits(v) == _bits(w)
        else:
            assert v == w


def test_round_trip_is_exact_to_the_bit(tmp_path, stereo_cal):
    path = tmp_path / "calibration.yaml"
    write_calibration(stereo_cal, path)
    back = read_calibration(path)
    assert_same_calibration(stereo_cal, back)
    # Writing what was read gives the same bytes: the file is a fixed point.
    write_calibration(back, tmp_path / "again.yaml")
    assert (tmp_path / "again.yaml").read_bytes() == path.read_bytes()


def test_top_of_file_keeps_the_design_shape(tmp_path, stereo_cal):
    path = tmp_path / "calibration.yaml"
    write_calibration(stereo_cal, path)
    d = yaml.safe_load(path.read_text())
    assert list(d)[:5] == ["schema_version", "method", "cameras", "rig", "residuals"]
    assert d["schema_version"] == 1
    cam0 = d["cameras"]["cam0"]
    assert list(cam0) == ["model", "image_size", "intrinsics", "distortion", "sigma", "T_rig_cam", "rms_px"]
    assert cam0["model"] == "pinhole-opencv"
    assert list(cam0["intrinsics"]) == ["fx", "fy", "cx", "cy"]
    assert list(cam0["distortion"]) == ["k1", "k2", "p1", "p2", "k3"]
    assert cam0["T_rig_cam"] == np.eye(4).tolist()
    t1 = np.array(d["cameras"]["cam1"]["T_rig_cam"])[:3, 3]
    assert d["rig"]["baseline_m"] == float(np.linalg.norm(t1))
    assert 0.0999 < d["rig"]["baseline_m"] < 0.1001
    assert d["residuals"] == {"rms_px": stereo_cal.residuals.rms_px, "views": 4, "points": 702, "outliers": 1}
    # A scripted reader sees plain numbers, not tags.
    assert "!!" not in path.read_text()


def test_single_camera_has_no_rig_and_default_options_are_not_written(tmp_path, mono_cal):
    d = calibration_to_dict(mono_cal)
    assert "rig" not in d
    assert "options" not in d["cameras"]["cam0"]


def test_non_default_model_options_round_trip(tmp_path, make, rng):
    models = [make.pinhole(rng, ("k1", "k2")), make.pinhole(rng, ()), make.kannala_brandt(rng), TsaiModel.example()]
    cal = make.calibration(models, rng)
    d = calibration_to_dict(cal)
    assert d["cameras"]["cam0"]["options"] == {"distortion": ["k1", "k2"]}
    assert d["cameras"]["cam1"]["options"] == {"distortion": []}
    assert "options" not in d["cameras"]["cam2"]
    write_calibration(cal, tmp_path / "c.yaml")
    assert_same_calibration(cal, read_calibration(tmp_path / "c.yaml"))


def test_undetermined_statistics_are_null(tmp_path, mono_cal):
    mono_cal.cameras["cam0"].rms_px = float("nan")
    mono_cal.cameras["cam0"].sigma["k3"] = float("nan")
    d = calibration_to_dict(mono_cal)
    assert d["cameras"]["cam0"]["rms_px"] is None and d["cameras"]["cam0"]["sigma"]["k3"] is None
    write_calibration(mono_cal, tmp_path / "c.yaml")
    back = read_calibration(tmp_path / "c.yaml")
    assert np.isnan(back.cameras["cam0"].rms_px) and np.isnan(back.cameras["cam0"].sigma["k3"])


def test_write_is_atomic_and_leaves_no_temporary_file(tmp_path, stereo_cal, monkeypatch):
    path = tmp_path / "calibration.yaml"
    path.write_text("old content\n")

    def fail(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(OutputError, match=r"calibration\.yaml: disk full"):
        write_calibration(stereo_cal, path)
    assert path.read_text() == "old content\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.yaml"]


def test_unwritable_calibration_is_refused_before_the_disk(tmp_path, stereo_cal):
    stereo_cal.views[1].T_rig_board[0, 3] = np.nan
    with pytest.raises(FileFormatError, match=r"views\[1\]\.T_rig_board\[0\]\[3\]: expected a finite number"):
        write_calibration(stereo_cal, tmp_path / "c.yaml")
    assert not (tmp_path / "c.yaml").exists()


# --- malformed files ------------------------------------------------------------------------
def _broken(stereo_cal, edit):
    d = calibration_to_dict(stereo_cal)
    edit(d)
    return d


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d["cameras"]["cam1"].update(T_rig_cam=d["cameras"]["cam1"]["T_rig_cam"][:3]),
            r"^cameras\.cam1\.T_rig_cam: expected 4x4, got 3x4$",
        ),
        (
            lambda d: d["cameras"]["cam1"]["T_rig_cam"][2].append(0.0),
            r"^cameras\.cam1\.T_rig_cam: expected 4x4, got 4 rows of lengths \[4, 5\]$",
        ),
        (lambda d: d["cameras"]["cam0"].pop("intrinsics"), r"^cameras\.cam0\.intrinsics: missing"),
        (lambda d: d.pop("residuals"), r"^residuals: missing"),
        (
            lambda d: d["cameras"]["cam0"]["intrinsics"].update(fx=float("nan")),
            r"^cameras\.cam0\.intrinsics\.fx: expected a finite number, got nan$",
        ),
        (
            lambda d: d["cameras"]["cam0"]["distortion"].update(k2="0.1x"),
            r"^cameras\.cam0\.distortion\.k2: expected a number, got text '0\.1x'$",
        ),
        (
            lambda d: d["cameras"]["cam0"].update(model="pinhole-magic"),
            r"^cameras\.cam0\.model: unknown camera model 'pinhole-magic'; known: .*pinhole-opencv",
        ),
        (lambda d: d.update(schema_version=2), r"^schema_version: 2 is newer than this rigcal reads \(1\)"),
        (
            lambda d: d["cameras"]["cam0"]["intrinsics"].pop("fx"),
            r"^cameras\.cam0: not a valid pinhole-opencv camera \(.*\['fx'\] missing",
        ),
        (
            lambda d: d["cameras"]["cam0"].update(image_size=[640]),
            r"^cameras\.cam0\.image_size: expected \[width, height\]",
        ),
        (
            lambda d: d["cameras"]["cam0"].update(image_size=[640, 0]),
            r"^cameras\.cam0\.image_size\[1\]: expected an integer >= 1, got 0$",
        ),
        (
            lambda d: d["cameras"]["cam1"]["T_rig_cam"][0].__setitem__(0, 2.0),
            r"^cameras\.cam1\.T_rig_cam: the rotation part is not a rotation",
        ),
        (lambda d: d["rig"].update(baseline_m=0.2), r"^rig\.baseline_m: 0\.2 disagrees with the cameras' T_rig_cam"),
        (
            lambda d: d["outliers"][0].update(camera="cam7"),
            r"^outliers\[0\]\.camera: camera 'cam7' is not among cameras",
        ),
        (lambda d: d["residuals"].update(views=True), r"^residuals\.views: expected an integer, got a boolean"),
        (lambda d: d.update(calibrations=[]), r"^calibrations: unknown top-level key"),
        (lambda d: d["cameras"]["cam0"].update(intrinsic={}), r"^cameras\.cam0\.intrinsic: unknown key"),
        (lambda d: d.update(cameras={}), r"^cameras: expected at least one camera$"),
    ],
)
def test_malformed_content_names_the_key(stereo_cal, edit, message):
    with pytest.raises(FileFormatError, match=message):
        calibration_from_dict(_broken(stereo_cal, edit))


def test_malformed_file_error_names_file_and_key(tmp_path, stereo_cal):
    path = tmp_path / "c.yaml"
    write_calibration(stereo_cal, path)
    text = re.sub(r"fx: [0-9.e+-]+", "fx: .nan", path.read_text(), count=1)
    path.write_text(text)
    with pytest.raises(
        FileFormatError, match=r"c\.yaml: cameras\.cam0\.intrinsics\.fx: expected a finite number, got nan"
    ):
        read_calibration(path)


def test_alias_bomb_is_refused_without_expanding(tmp_path):
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match=r"bomb\.yaml: line 1: a0: YAML anchors and aliases"):
        read_calibration(path)


def test_not_yaml_and_missing_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("cameras: [unclosed\n")
    with pytest.raises(FileFormatError, match=r"c\.yaml: line 2, column 1: not valid YAML"):
        read_calibration(path)
    with pytest.raises(FileFormatError, match=r"nope\.yaml: no such file"):
        read_calibration(tmp_path / "nope.yaml")
    path.write_text("- 1\n- 2\n")
    with pytest.raises(FileFormatError, match=r"c\.yaml: top level: expected a mapping, got a list of 2"):
        read_calibration(path)


def test_python_tags_are_refused(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("schema_version: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(FileFormatError, match=r"line 1: schema_version: the YAML tag .*python/object/apply"
                                              r":os\.system is not allowed"):
        read_calibration(path)


def test_truth_files_with_more_top_level_keys_read_when_not_strict(tmp_path, stereo_cal):
    d = calibration_to_dict(stereo_cal)
    d["stage_motions"] = [[0.0, 1.0]]
    path = tmp_path / "truth.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    with pytest.raises(FileFormatError, match="stage_motions: unknown top-level key"):
        read_calibration(path)
    assert_same_calibration(stereo_cal, read_calibration(path, strict=False))


def test_the_solve_record_round_trips_exactly(tmp_path, stereo_cal):
    """What a result was solved from (as mrcal's optimization_inputs) reads back equal, field by field."""
    record = SolveRecord(method="selfcal",
                         options={"camera_model": "p4", "features": "sift", "known_length": [0, 5, 0.2],
                                  "known_baseline_m": 0.1 + 0.2, "bundle": True},
                         detector={"method": "auto", "version": "0.1.0"},
                         target={"type": "charuco", "cols": 7, "rows": 7, "square_m": 0.04},
                         input="/bench/session-7", views=("0", "2", "10"))
    assert solve_record(stereo_cal) is None
    set_solve_record(stereo_cal, record)
    write_calibration(stereo_cal, tmp_path / "c.yaml")
    back = solve_record(read_calibration(tmp_path / "c.yaml"))
    assert back == record
    assert _bits(back.options["known_baseline_m"]) == _bits(0.1 + 0.2)
    assert yaml.safe_load((tmp_path / "c.yaml").read_text())["solve"]["inputs"]["views"] == ["0", "2", "10"]


@pytest.mark.parametrize("edit, message", [
    (lambda r: r.pop("method"), "solve.inputs.method: missing"),
    (lambda r: r.update(views="0,1"), "solve.inputs.views: expected a list of view names"),
    (lambda r: r.update(seed=3), "solve.inputs.seed: unknown key of the solve record"),
])
def test_a_damaged_solve_record_names_the_key(stereo_cal, edit, message):
    set_solve_record(stereo_cal, SolveRecord(method="bundle", input="s", views=("0",)))
    d = calibration_to_dict(stereo_cal)
    edit(d["solve"]["inputs"])
    with pytest.raises(FileFormatError, match=re.escape(message)):
        solve_record(calibration_from_dict(d))
