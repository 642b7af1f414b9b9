"""The turntable-only scenario through ``rigcal demo``: the board never leaves the image's centre,
``--model auto`` keeps the lean model that the centre supports (k1 p1 p2), and the verdict's
whole-image σ is the larger of that model's own and the σ of the pinhole family's richest model
(OpenCV's five terms) refitted on the same corners, taken at the rays the calibrated model gives
the pixels (``calib/assess.py``).

The lean model's own σ at the image corners (0.45 / 0.38 px) is far below its error there
(8.95 / 10.0 px, 20 and 26 times more): it cannot contain its own bias. The five-term reference
says what the data know of the corners: 28.8 / 169 px, every corner with a σ although cam1's
five-term fit folds inside the image. So the σ the verdict states is never below half the actual
error; it is not within 2× of it from above (actual / predicted 0.31 and 0.06): the lean model
is nearer the truth than anything the data constrain, because the truth's k2 and k3 are small,
which no corner in the centre shows. (The five-term fit's own corner error, 56 / 88 px, is within
2× of that σ: 1.95 and 0.52.)
"""

from __future__ import annotations

CAMERAS = ("cam0", "cam1")


def check(s: dict, name: str, camera: str) -> dict:
    return next(c for c in s["verdict"]["checks"] if c["name"] == name and c["camera"] == camera)


def test_turntable_only_uncertainty_fails_with_the_rich_models_sigma_in_both_cameras(turntable_only_demo) -> None:
    _, status, s = turntable_only_demo
    assert status == 1 and s["ok"] is False and s["verdict"]["line"].startswith("NOT TRUSTWORTHY")
    for cam in CAMERAS:
        cov = check(s, "coverage", cam)
        assert not cov["pass"] and cov["value"] >= 3 and "bottom-left" in cov["action"]
        u = check(s, "uncertainty", cam)
        # named in the one line, with the regions to capture as its action
        assert f"uncertainty[{cam}]" in s["verdict"]["line"] and u["action"] == cov["action"]
        # the lean model alone gives cam0 0.45 px, under the 0.5 px limit: it would pass
        assert not u["pass"] and u["value"] > 20 * u["limit"], u
        assert "the calibrated pinhole-opencv k1 p1 p2" in u["detail"]
        assert "the pinhole-opencv k1 k2 p1 p2 k3 refitted on the same corners" in u["detail"]


def test_turntable_only_predicted_corner_sigma_is_never_below_half_the_actual_error(turntable_only_demo) -> None:
    _, _, s = turntable_only_demo
    for cam in CAMERAS:
        e = s["truth_error"][cam]
        by_model = e["corner_sigma_by_model_px"]
        own = next(v for k, v in by_model.items() if k.startswith("the calibrated "))
        rich = next(v for k, v in by_model.items() if k.endswith("refitted on the same corners"))
        # a σ at all four corners, even where the five-term fit folds (cam1)
        assert e["corners_without_sigma"] == 0 and rich is not None
        assert e["predicted_corner_sigma_px"] == max(own, rich) == s["predicted_corner_sigma_px"][cam]
        actual = s["actual_corner_error_px"][cam]
        assert actual > 15 * own  # the lean model's own σ cannot hold its bias (20 × and 26 × below)
        assert actual <= 2.0 * e["predicted_corner_sigma_px"], e
