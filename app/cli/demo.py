"""``rigcal demo``: capture a simulated session of a named kind and run the jobs that belong to it."""

from __future__ import annotations

import argparse

#: shown at the end of ``rigcal demo --help``
EXAMPLES = (
    "rigcal demo --out demo-session",
    "rigcal demo --list",
    "rigcal demo --scenario turntable-stereo --model fisheye --out fisheye-session",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="turntable-stereo", help="the kind of session (see --list)")
    p.add_argument("--list", action="store_true", help="name the scenarios and exit")
    p.add_argument("--out", default="demo-session", help="session folder to create (must not exist or be empty)")
    p.add_argument("--poses", type=int, help="number of poses (default: the scenario's sweep)")
    p.add_argument("--model", default="pinhole", choices=["pinhole", "fisheye"], help="the simulated lenses")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated noise")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rigcal.app.cli import emit
    from rigcal.app.demos.scenarios import SCENARIOS, DemoRequest
    from rigcal.calib.errors import InputError

    if args.list:
        emit(args, {"scenarios": {n: s.description for n, s in SCENARIOS.items()}},
             "\n".join(f"{n:24s} {s.description}" for n, s in SCENARIOS.items()))
        return 0
    if args.scenario not in SCENARIOS:
        raise InputError(f"unknown scenario {args.scenario!r}; rigcal demo --list names them")
    req = DemoRequest(out=Path(args.out), poses=args.poses, model=args.model, seed=args.seed,
                      progress=not (args.no_progress or args.json))
    result = SCENARIOS[args.scenario].run(req)
    result["scenario"] = args.scenario
    v = result.get("validation", {})
    human = [f"session {result['session']}: rms {result['rms_px']:.4f} px over {result['points']} corners, "
             f"{result['views']} views"]
    if "baseline_m" in result:
        human.append(f"baseline {result['baseline_m'] * 1000:.3f} mm "
                     f"(truth {v['baseline']['truth_m'] * 1000:.3f} mm)")
    human.extend(result.get("demo_lines", []))  # a scenario's own figures (selfcal: its named chains)
    if "turntable" in v:
        t = v["turntable"]
        human.append(f"turntable axis error {t['axis_error_deg']:.4f} deg, "
                     f"position {t['axis_position_error_m'] * 1000:.3f} mm, "
                     f"step error mean {t['step_error_deg']['mean']:+.4f} deg")
    if "truth_error" in result:  # the turntable demos: coverage, the whole image against the truth, the verdict
        from rigcal.app.demos.turntable import demo_lines

        human.extend(demo_lines(result))
        verdict = result.get("verdict") or {}
        human.append(verdict.get("line") or "NOT TRUSTWORTHY: no verdict was made of this calibration")
        human.append(f"validation {'PASS' if v.get('pass') else 'FAIL'}; demo {'PASS' if result['ok'] else 'FAIL'}; "
                     f"wrote {result['calibration']}, recording {result['recording']}, truth {result['truth']}")
    else:
        human.append(f"validation {'PASS' if result['ok'] else 'FAIL'}; wrote {result['calibration']}, "
                     f"recording {result['recording']}, truth {result['truth']}")
    human.extend(_exports_text(result.get("exports", {})))
    emit(args, result, "\n".join(human))
    return 0 if result["ok"] else 1


#: how the demo's summary names the export formats
_FORMAT_NAMES = {"opencv": "OpenCV", "ros": "ROS", "kalibr": "Kalibr"}


def _exports_text(exports: dict) -> list[str]:
    """One line per export: the format and where it went, or why it could not be written."""
    lines = []
    for fmt, e in exports.items():
        name = _FORMAT_NAMES.get(fmt, fmt)
        if "error" in e:
            lines.append(f"export {name}: {e['error']}" if e["error"].startswith("not written")
                         else f"export {name}: not written: {e['error']}")
        else:
            refit = (f" (refitted to its {'/'.join(e['refitted_to'])} model: largest difference "
                     f"{e['max_px']:.3f} px over the image)" if e.get("refitted_to") else "")
            lines.append(f"export {name}: {', '.join(e['written'])}{refit}")
    return lines
