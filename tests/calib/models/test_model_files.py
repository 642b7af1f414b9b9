"""Every registered camera model in the calibration files: rigcal's own calibration.yaml and JSON
round-trip it to the bit; the foreign formats (OpenCV, ROS, Kalibr) hold it exactly, or refuse it
with LossyConversionError and write nothing, or refit it when asked to approximate.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
import yaml

from rigcal.calib.calibration import Calibration, CameraResult, Residuals
from rigcal.calib.io.convert import LossyConversionError
from rigcal.calib.io.formats import read_any, write_any
from rigcal.calib.models import EUCM, DoubleSphere, Omnidir, known_models, model_class


def _skewed_omnidir() -> Omnidir:
    m = Omnidir.example()
    return Omnidir.from_values(m.image_size, m.params_dict() | {"s": 0.37})


def _zero_skew_kept() -> Omnidir:
    m = Omnidir.example()
    return Omnidir.from_values(m.image_size, m.params_dict() | {"s": 0.0}, skew=True)


MODELS = {name: (lambda n=name: model_class(n).example()) for name in known_models()}
MODELS["omnidir-skewed"] = _skewed_omnidir
MODELS["omnidir-zero-skew-kept"] = _zero_skew_kept

#: The models OpenCV's and ROS's pinhole/fisheye files cannot hold.
UNHELD = ("double-sphere", "eucm", "omnidir", "omnidir-skewed")
#: The ones Kalibr holds exactly (omni-radtan, ds-none, eucm-none); a skewed omnidir it cannot.
KALIBR_HELD = ("double-sphere", "eucm", "omnidir")


def calibration_of(model) -> Calibration:
    rng = np.random.default_rng(0)
    # parameters with full 53-bit mantissas, so that a lossy float format would show
    model = model.with_params(model.params * (1 + 1e-9 * rng.normal(size=model.params.shape[0])))
    cam = CameraResult(model=model, sigma={n: 1e-3 * (i + 1) for i, n in enumerate(model.param_names)}, rms_px=0.31)
    return Calibration(method="test", cameras={"cam0": cam}, residuals=Residuals(0.31, 12, 480))


def _bits(a: np.ndarray) -> list[bytes]:
    return [struct.pack("<d", float(x)) for x in a]


@pytest.mark.parametrize("fmt", ["rigcal", "json"])
@pytest.mark.parametrize("name", list(MODELS))
def test_rigcal_files_round_trip_every_model_to_the_bit(tmp_path, name, fmt):
    cal = calibration_of(MODELS[name]())
    out = tmp_path / f"cal.{fmt}"
    write_any(cal, fmt, out)
    back, detected = read_any(out)
    assert detected == fmt
    a, b = cal.cameras["cam0"].model, back.cameras["cam0"].model
    assert type(b) is type(a) and b.image_size == a.image_size
    assert b.param_names == a.param_names and b.options() == a.options()
    assert _bits(b.params) == _bits(a.params)
    assert back.cameras["cam0"].sigma == cal.cameras["cam0"].sigma


def test_omnidir_skew_in_calibration_yaml(tmp_path):
    """``s`` is written under intrinsics when it is a parameter, with ``options: {skew: true}``."""
    write_any(calibration_of(_zero_skew_kept()), "rigcal", tmp_path / "kept.yaml")
    cam = yaml.safe_load((tmp_path / "kept.yaml").read_text())["cameras"]["cam0"]
    assert list(cam["intrinsics"]) == ["xi", "fx", "fy", "s", "cx", "cy"] and cam["intrinsics"]["s"] == 0.0
    assert list(cam["distortion"]) == ["k1", "k2", "p1", "p2"]
    assert cam["options"] == {"skew": True}
    write_any(calibration_of(Omnidir.example()), "rigcal", tmp_path / "plain.yaml")
    cam = yaml.safe_load((tmp_path / "plain.yaml").read_text())["cameras"]["cam0"]
    assert list(cam["intrinsics"]) == ["xi", "fx", "fy", "cx", "cy"] and "options" not in cam


@pytest.mark.parametrize(
    "name, fmt",
    [(n, f) for n in UNHELD for f in ("opencv", "ros")] + [("omnidir-skewed", "kalibr")],
)
def test_foreign_formats_refuse_the_omnidirectional_models_and_write_nothing(tmp_path, name, fmt):
    cal = calibration_of(MODELS[name]())
    out = tmp_path / f"cal.{fmt}.yaml"
    model_name = cal.cameras["cam0"].model.name
    expected = rf"cam0: .* cannot hold this {model_name} camera exactly.*--approximate"
    with pytest.raises(LossyConversionError, match=expected):
        write_any(cal, fmt, out)
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", KALIBR_HELD)
def test_kalibr_holds_the_omnidirectional_models_exactly(tmp_path, name):
    cal = calibration_of(MODELS[name]())
    out = tmp_path / "camchain.yaml"
    write_any(cal, "kalibr", out)
    back, detected = read_any(out)
    assert detected == "kalibr"
    a, b = cal.cameras["cam0"].model, back.cameras["cam0"].model
    assert type(b) is type(a) and b.image_size == a.image_size and b.param_names == a.param_names
    assert np.array_equal(b.params, a.params)


@pytest.mark.parametrize(
    "model, worst_px", [(DoubleSphere.example(), 0.01), (EUCM.example(), 0.01), (Omnidir.example(), 0.5)],
    ids=["double-sphere", "eucm", "omnidir"],
)
def test_approximate_export_refits_kannala_brandt_over_the_image(tmp_path, model, worst_px):
    report = write_any(calibration_of(model), "opencv", tmp_path / "cal.yml", approximate=True)
    held = report.summary()["cameras"]["cam0"]
    assert held["model"] == "kannala-brandt" and not held["exact"]
    assert held["max_px"] <= worst_px
