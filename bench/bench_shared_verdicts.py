"""The verdict of ``rigcal calibrate`` on every shared real data set, through the command line.

One row per (data set, command): each command is ``rigcal.app.cli.main([... , "--json"])`` run in
this process with the default options (``--model auto``, the default method) unless the data set
needs its own method or option (a point file's method, a corner folder's image size, Willson's
sensor constants); its outputs go to a temporary folder. A row gives the exit status, the verdict,
the chosen model, the fit (RMS against the limit from the detector's noise), the worst projection σ
over the image per camera, and every failed check as ``name[camera] value/limit unit``; a second
table gives each failed check's detail and the action the verdict names, in the verdict's words. A
command that errors gives a row with its error, and the others still run.

The shared data are the folder beside the repository (``RIGCAL_SHARED_DATA`` to point elsewhere);
each folder's README says what its published reference is. ``s`` is the command's wall time.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rigcal.app.cli import main
from rigcal.testing.shared_data import SHARED_DATA, WILLSON_SENSOR_YAML

#: the board of OpenCV's sample stereo images: 9 x 6 inner corners, Bouguet's 30 mm squares
CHESSBOARD_9X6 = "chessboard:10x7:0.030"



@dataclass(frozen=True)
class Case:
    """One command on one data set: ``args`` between ``calibrate`` and the output options;
    ``{data}`` stands for the data set's folder and ``{tmp}`` for the run's temporary folder."""

    data: str
    command: str
    args: tuple[str, ...]


CASES = [
    Case("opencv_stereo_chessboard_9x6", "stereo (--left/--right)",
         ("{data}", "--left", "left*.jpg", "--right", "right*.jpg", "--target", CHESSBOARD_9X6)),
    Case("opencv_stereo_chessboard_9x6", "left alone", ("{data}/left*.jpg", "--target", CHESSBOARD_9X6)),
    Case("opencv_testdata_calib1_points", "--method tsai", ("--method", "tsai", "--points", "{data}/calib1.dat")),
    Case("opencv_testdata_calib1_points", "--method nonlinear",
         ("--method", "nonlinear", "--points", "{data}/calib1.dat")),
    Case("zhang_1998_msr", "--method tsai", ("--method", "tsai", "--points", "{data}/Model.txt",
                                             "--image-size", "640x480")),
    Case("zhang_1998_msr", "--method nonlinear", ("--method", "nonlinear", "--points", "{data}/Model.txt",
                                                  "--image-size", "640x480")),
    # Zhang's images show separate squares, which no detector of rigcal reads: the board bundle can
    # only take his corner files, and the row says whether the command line accepts them
    Case("zhang_1998_msr", "bundle (default) on the point file",
         ("--points", "{data}/Model.txt", "--image-size", "640x480")),
    Case("tsai_willson_noncoplanar_synthetic", "--method tsai",
         ("--method", "tsai", "--points", "{data}/ncc_data.txt", "--sensor", "{tmp}/sensor.yaml")),
    Case("opencv_fisheye_stereo_points_calib3_JY", "--model fisheye",
         ("{data}", "--image-size", "1280x800", "--model", "fisheye")),
    Case("opencv_fisheye_stereo_points_calib3_JY", "default (auto)", ("{data}", "--image-size", "1280x800")),
    Case("niftycal_laparoscope_stereo_points", "default (auto)", ("{data}", "--image-size", "1920x1080")),
    Case("niftycal_polaris_handeye_stereo_sequence", "default (auto)", ("{data}", "--image-size", "1920x540")),
]


def argv_of(case: Case, tmp: Path) -> list[str]:
    """The full argument list of ``case``: the outputs into ``tmp``, ``--json`` last."""
    data = SHARED_DATA / case.data
    args = [a.replace("{data}", str(data)).replace("{tmp}", str(tmp)) for a in case.args]
    return ["calibrate", *args, "--out", str(tmp / "calibration.yaml"), "--recording", str(tmp / "calibration.rrd"),
            "--json"]


def run_case(case: Case) -> tuple[int, dict[str, Any], float, list[str]]:
    """Exit status, the JSON summary (the last line of stdout), wall time (s) and the argv of ``case``."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        (tmp / "sensor.yaml").write_text(WILLSON_SENSOR_YAML)
        argv = argv_of(case, tmp)
        out, err = io.StringIO(), io.StringIO()
        t0 = time.perf_counter()
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                status = main(argv)
        except Exception as e:  # a bug the command line let through: the row says so, the others run
            return -1, {"error": f"{type(e).__name__}: {e}"}, time.perf_counter() - t0, argv
        seconds = time.perf_counter() - t0
    lines = out.getvalue().strip().splitlines()
    try:
        summary = json.loads(lines[-1])
    except (IndexError, json.JSONDecodeError):
        last = err.getvalue().strip().splitlines()
        summary = {"error": last[-1] if last else "no JSON summary on stdout"}
    return status, summary, seconds, argv


def _num(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return f"{v:.3g}" if isinstance(v, (int, float)) else str(v)


def _cell(text: str) -> str:
    """``text`` safe inside a Markdown table cell (the verdict's words hold ``|ρ|``, an error ``a|b``)."""
    return text.replace("|", "\\|")


def _label(check: dict[str, Any]) -> str:
    return check["name"] + (f"[{check['camera']}]" if check.get("camera") else "")


def chosen_model(summary: dict[str, Any]) -> str:
    """The model ``--model auto`` chose (its label), else the model each camera has."""
    sel = summary.get("model_selection")
    if isinstance(sel, dict) and sel.get("chosen"):
        return str(sel["chosen"])
    if isinstance(sel, dict):  # one selection per camera
        per = [f"{cam} {s['chosen']}" for cam, s in sel.items() if isinstance(s, dict) and s.get("chosen")]
        if per:
            return ", ".join(per)
    cams = summary.get("cameras")
    if isinstance(cams, dict) and cams:
        names = {c.get("model") for c in cams.values() if isinstance(c, dict)}
        if len(names) == 1:
            return str(names.pop())
        return ", ".join(f"{k} {c.get('model')}" for k, c in cams.items())
    return str(summary.get("model", "–"))


def row_of(case: Case, status: int, summary: dict[str, Any], seconds: float) -> dict[str, Any]:
    """The table's row of one command's result."""
    row: dict[str, Any] = {"data": case.data, "command": case.command, "exit": status,
                           "views": summary.get("views", "–")}
    if "verdict" not in summary:
        row.update(verdict="ERROR", model="–", fit="–", uncertainty_worst_px="–",
                   failed_checks=_cell(summary.get("error", "no verdict in the summary")), s=seconds)
        return row
    checks = summary["verdict"].get("checks", [])
    line = summary["verdict"].get("line", "")
    fits = [c for c in checks if c["name"] == "fit"]
    worst = [c for c in checks if c["name"] == "uncertainty"]
    failed = [c for c in checks if not c["pass"]]
    row.update(
        verdict="NOT TRUSTWORTHY" if line.startswith("NOT") else line.split(":")[0],
        model=chosen_model(summary),
        fit=", ".join(f"{c.get('camera') or ''} {_num(c['value'])}/{_num(c['limit'])}".strip() for c in fits) or "–",
        uncertainty_worst_px=", ".join(f"{c.get('camera') or ''} {_num(c['value'])}".strip() for c in worst) or "–",
        failed_checks=", ".join(f"{_label(c)} {_num(c['value'])}/{_num(c['limit'])} {c.get('unit') or ''}".strip()
                                + (" (advisory)" if c.get("advisory") else "") for c in failed) or "none",
        s=seconds,
    )
    return row


def failed_rows(case: Case, summary: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per failed check of one command: its figures, the verdict's detail and action."""
    return [{"data": case.data, "command": case.command, "check": _label(c),
             "value/limit": f"{_num(c['value'])}/{_num(c['limit'])} {c.get('unit') or ''}".strip(),
             "detail": _cell(c.get("detail", "")), "action": _cell(c.get("action", ""))}
            for c in summary.get("verdict", {}).get("checks", []) if not c["pass"]]


def run() -> dict[str, list[dict[str, Any]]]:
    verdicts, failed = [], []
    for case in CASES:
        status, summary, seconds, _ = run_case(case)
        verdicts.append(row_of(case, status, summary, seconds))
        failed += failed_rows(case, summary)
    return {"verdicts": verdicts, "failed checks, in the verdict's words": failed}


if __name__ == "__main__":
    from .common import markdown_table

    for title, rows in run().items():
        print(f"### {title}\n\n{markdown_table(rows)}\n")
