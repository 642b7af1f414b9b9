"""The plan panel lists suggested poses as the command line prints them: as a person types them."""

from __future__ import annotations


def test_the_plan_panel_lists_suggested_poses_rounded(qtbot, window):
    pp = window.plan_panel
    pp.show_coverage({"cameras": {}, "missing": ["tilt beyond +20° about y (cam0)"],
                      "suggestions": [{"position": {"A": -24.8295, "X": 10.0}, "covers": ["tilt"],
                                       "summary": "tilt beyond +20° about y (cam0)"}]})
    items = [pp.missing.item(i).text() for i in range(pp.missing.count())]
    assert "suggested pose A=-24.8, X=10: tilt beyond +20° about y (cam0)" in items
