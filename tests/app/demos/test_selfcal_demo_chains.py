"""``rigcal demo --scenario selfcal-planar``: the paper's chain (the planar-only case of Horaud,
Csurka & Demirdjian 2000 Corollary 1.2: the 6 planar motions as captured, no bundle) measured
before any bundle beside the full chain, each named, and Table II beside them."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from rigcal.app.cli import main
from rigcal.calib.selfcal.paper_tables import PAPER_TABLES
from rigcal.testing.verdicts import failed_labels, verdict_status


@pytest.fixture(scope="module")
def planar_demo(tmp_path_factory):
    """``rigcal demo --scenario selfcal-planar --json`` (its default plan): status and summary."""
    out = tmp_path_factory.mktemp("selfcal-planar") / "s"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        status = main(["demo", "--out", str(out), "--no-progress", "--scenario", "selfcal-planar", "--json"])
    return status, json.loads(buf.getvalue().strip().splitlines()[-1])


def test_the_planar_only_case_is_the_paper_chain_on_the_captured_planar_motions(planar_demo):
    status, s = planar_demo
    v = s["validation"]
    paper, full = v["chains"]["paper"], v["chains"]["full"]
    assert paper["name"] == "paper" and paper["stages"] == []
    # the 6 captured motions, consecutive, each typed planar: used as planar
    assert [(m["from"], m["to"]) for m in paper["motions"]] == [(k, k + 1) for k in range(6)]
    assert [m["type"] for m in paper["motions"]] == ["planar"] * 6
    # the full chain composes them: 21 motions, most of them general
    assert full["name"] == "full" and len(v["motions"]) == 21
    assert sum(m["type"] == "general" for m in v["motions"]) >= 12
    # linear_error is the paper's chain, measured before any bundle, not the full chain's K
    for cam in ("cam0", "cam1"):
        assert v["cameras"][cam]["linear_error"] == paper["error"][cam]
        assert v["cameras"][cam]["linear_error"] != v["cameras"][cam]["before_rig_bundle_error"]
    # the demo's 2 % limit applies to the paper's chain when it meets it, else to the full chain
    assert v["limit_applies_to"] == ("paper" if paper["max_error"] <= 0.02 else "full")
    assert full["max_error"] < paper["max_error"]  # 1.1 % against 3.9 % seen (seed 0)
    # the truth comparison passes (1.08 % of α, baseline 0.16 % seen); the demo vouches only as the
    # calibration's verdict does, and selfcal gives no covariance: ok False, exit 1
    assert s["truth_comparison_pass"] is True
    assert (v["chains"][v["limit_applies_to"]]["max_error"] <= 0.02 and abs(v["baseline"]["relative_error"]) <= 0.02)
    assert status == 1 and s["ok"] is False and verdict_status(s) == "fail"
    assert failed_labels(s) == {f"{name}[{cam}]" for name in ("fit", "coverage", "uncertainty", "identifiability")
                                for cam in ("cam0", "cam1")}
    t = PAPER_TABLES["planar"]
    assert v["paper_table"]["table"] == "Table II" and v["paper_table"]["left"] == list(t["left"])
    lines = "\n".join(s["demo_lines"])
    assert s["demo_lines"][-1] == f"calibration: {s['verdict']['line']}"  # printed: NOT TRUSTWORTHY, and why
    assert "paper chain (Horaud, Csurka & Demirdjian 2000 exactly" in lines and "Corollary 1.2" in lines
    assert "chain full: the paper's chain with reweighting, affine bundle, projective bundle, all pairs, bundle" \
        in lines
    assert "Table II (6 planar motions in 6 distinct planes, real data), K error % of α: left alpha 1.37" in lines
    assert f"largest {paper['max_error'] * 100:.2f} %" in lines
