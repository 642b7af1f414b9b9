"""Capture plans: YAML in, a flat list of plain-data steps out (no hardware involved).

Format (DESIGN.md, extended)::

    schema_version: 1
    target: charuco-11x8-30mm.yaml      # file, short form (chessboard:9x6:0.025) or mapping
    camera: sim:stereo                  # or {device: sim:stereo, controls: {gain: 0}}
    stage: {device: sim:turntable,
            axes: {A: {unit: deg, min: -360, max: 360, speed: 30}}}   # speed: unit/s, for estimates;
                                        # letter/scale (GRBL), address/axis/per_microstep (Zaber)
    settle_s: 0.3                       # wait after each move (seconds)
    shots: 1                            # captures per pose (each one a step)
    repeats: 1                          # run the whole pose list this many times
    exposures: [0.004, 0.008]           # exposure bracket (camera exposure control, seconds)
    retries: 2                          # re-grabs of a shot that fails its gates
    gates: {min_corners: 12, min_sharpness: 20, ...}   # see app/capture/gates.py GateConfig
    nominal_baseline_m: 0.100           # the rig's specified baseline (metres): rigcal calibrate
                                        # says when the result disagrees with it (nominal_baseline)
    poses:
      - sweep: {A: [0, 350, 10]}        # start, stop (inclusive), step; several axes = a grid
      - {A: 45}                         # one pose
      - {A: 90, shots: 3, settle_s: 1}  # per-pose overrides of shots, settle_s, exposures

Every error is a :class:`PlanError` naming the file, the line and the field.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rigcal.calib.errors import FileFormatError, InputError
from rigcal.calib.io.yamlsafe import load_yaml_lines
from rigcal.calib.units import UNITS, UnitError, check_unit
from rigcal.drivers.protocols import Axis

PLAN_SCHEMA_VERSION = 1
_TOP_KEYS = {"schema_version", "target", "camera", "stage", "settle_s", "shots", "repeats",
             "exposures", "retries", "gates", "poses", "name", "description", "grab_s",
             "validation",  # tolerances for rigcal validate (read by calib/validate.py)
             "nominal_baseline_m"}  # the rig's specified baseline, checked by rigcal calibrate
_POSE_OPTS = {"shots", "settle_s", "exposures"}
#: fields of a stage axis: limits and speed, and the mapping onto a controller (GRBL ``letter`` and
#: ``scale``; Zaber ``address``, ``axis``, ``per_microstep``)
_AXIS_KEYS = ("unit", "min", "max", "speed", "letter", "scale", "address", "axis", "per_microstep")
#: sweeps larger than this are refused: a typo (step 0.01 instead of 10) must not make a million poses
MAX_STEPS = 100_000


class PlanError(InputError):
    """A plan file is wrong; the message names the file, line and field."""


@dataclass(frozen=True)
class PlanStep:
    """One capture of a plan, as plain data.

    ``index`` numbers the step (and its frame files); ``pose`` numbers distinct stage positions in
    plan order (shots and exposures of one position share it); ``entry`` is the index in ``poses:``
    and ``line`` its line in the file (0 when unknown); ``position`` axis -> target (axis units);
    ``repeat``, ``shot`` count from 0; ``exposure`` the exposure control value or None;
    ``settle_s`` the wait after a move to this position.
    """

    index: int
    pose: int
    entry: int
    line: int
    position: dict[str, float]
    repeat: int = 0
    shot: int = 0
    exposure: float | None = None
    settle_s: float = 0.0

    def describe(self) -> str:
        pos = ", ".join(f"{k}={v:g}" for k, v in self.position.items()) or "(no stage)"
        extra = f" shot {self.shot}" + (f" exposure {self.exposure:g}" if self.exposure is not None else "")
        where = f" (poses[{self.entry}], line {self.line})" if self.line else f" (poses[{self.entry}])"
        return f"step {self.index}: pose {self.pose} {pos}{extra}{where}"

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "pose": self.pose, "entry": self.entry, "line": self.line,
                "position": dict(self.position), "repeat": self.repeat, "shot": self.shot,
                "exposure": self.exposure, "settle_s": self.settle_s}


@dataclass
class Plan:
    """A validated plan. ``raw`` is the plain mapping it came from (stored in ``session.yaml``)."""

    target: str | dict[str, Any] | None
    camera: str | None
    camera_controls: dict[str, Any]
    stage: str | None
    axes: dict[str, Axis]
    speeds: dict[str, float]
    settle_s: float
    shots: int
    repeats: int
    exposures: list[float] | None
    retries: int
    gates: dict[str, Any]
    entries: list[dict[str, Any]]
    raw: dict[str, Any]
    source: str = "<plan>"
    grab_s: float = 0.1
    lines: dict[tuple, int] = field(default_factory=dict, repr=False)
    driver_axes: dict[str, dict[str, Any]] = field(default_factory=dict)

    def steps(self) -> list[PlanStep]:
        """Every capture in order: repeats × entries × positions × exposures × shots."""
        out: list[PlanStep] = []
        pose = -1
        last_key: tuple | None = None
        for rep in range(self.repeats):
            for ei, entry in enumerate(self.entries):
                line = self.lines.get(("poses", ei), 0)
                shots = int(entry.get("shots", self.shots))
                settle = float(entry.get("settle_s", self.settle_s))
                exposures = entry.get("exposures", self.exposures) or [None]
                for position in _positions(entry):
                    key = (rep, ei, tuple(sorted(position.items())))
                    if key != last_key:
                        pose += 1
                        last_key = key
                    for exp in exposures:
                        for shot in range(shots):
                            out.append(PlanStep(len(out), pose, ei, line, position, rep, shot,
                                                None if exp is None else float(exp), settle))
        return out

    def estimate_duration(self, start: dict[str, float] | None = None) -> float:
        """Estimated run time in seconds: moves at the axes' ``speed`` (simultaneous axes, the slowest
        sets the time), settle after each move, ``grab_s`` per shot."""
        pos = dict(start or {})
        total = 0.0
        for st in self.steps():
            if st.position and st.position != {k: pos.get(k) for k in st.position}:
                t = 0.0
                for k, v in st.position.items():
                    speed = self.speeds.get(k, 0.0)
                    if k in pos and speed > 0:
                        t = max(t, abs(v - pos[k]) / speed)
                total += t + st.settle_s
                pos.update(st.position)
            total += self.grab_s
        return total

    def moves(self) -> list[dict[str, float]]:
        """The distinct stage targets in the order they are sent."""
        out: list[dict[str, float]] = []
        for st in self.steps():
            if st.position and (not out or out[-1] != st.position):
                out.append(dict(st.position))
        return out


def _positions(entry: dict[str, Any]) -> list[dict[str, float]]:
    if "sweep" in entry:
        axes = list(entry["sweep"])
        values = [_sweep_values(*entry["sweep"][a]) for a in axes]
        return [dict(zip(axes, combo)) for combo in itertools.product(*values)]
    return [{k: float(v) for k, v in entry.items() if k not in _POSE_OPTS}]


def _position_count(entry: dict[str, Any]) -> int:
    """How many positions ``entry`` expands to, computed without building them."""
    if "sweep" in entry:
        return math.prod(_sweep_count(*entry["sweep"][a]) for a in entry["sweep"])
    return 1


def _sweep_count(start: float, stop: float, step: float) -> int:
    """The number of values of ``_sweep_values(start, stop, step)``, without building them."""
    n = (stop - start) / step
    if not math.isfinite(n):
        return MAX_STEPS + 1
    return max(int(math.floor(n + 1e-9)) + 1, 0)


def _sweep_values(start: float, stop: float, step: float) -> list[float]:
    """start, start+step, … up to stop inclusive (within 1e-9 of a step), like a person reads it."""
    n = _sweep_count(start, stop, step)
    return [float(round(start + i * step, 12)) for i in range(n)]


# ---- loading ------------------------------------------------------------------------------
def _compose(text: str, source: str) -> tuple[Any, dict[tuple, int]]:
    """Safe-load YAML within the budgets of ``calib/io/yamlsafe`` (no aliases, bounded depth and
    scalars) and keep the line (1-based) of every node by its path of keys/indices."""
    try:
        return load_yaml_lines(text, source)
    except FileFormatError as e:
        raise PlanError(str(e)) from None


class _Checker:
    def __init__(self, source: str, lines: dict[tuple, int]) -> None:
        self.source = source
        self.lines = lines

    def where(self, path: tuple) -> str:
        p = path
        while p and p not in self.lines:
            p = p[:-1]
        line = self.lines.get(p)
        name = _path_name(path)
        return f"{self.source}" + (f" line {line}" if line else "") + (f", field {name}" if name else "")

    def fail(self, path: tuple, msg: str) -> PlanError:
        return PlanError(f"{self.where(path)}: {msg}")

    def number(self, d: dict, key: str, path: tuple, *, default: float | None = None,
               minimum: float | None = None, integer: bool = False) -> float:
        if key not in d:
            if default is None:
                raise self.fail(path, f"missing required field {key!r}")
            return default
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.fail((*path, key), f"must be a number, found {v!r}")
        if integer and int(v) != v:
            raise self.fail((*path, key), f"must be a whole number, found {v!r}")
        if minimum is not None and v < minimum:
            raise self.fail((*path, key), f"must be at least {minimum:g}, found {v!r}")
        return int(v) if integer else float(v)


def _path_name(path: tuple) -> str:
    s = ""
    for p in path:
        s += f"[{p}]" if isinstance(p, int) else (f".{p}" if s else str(p))
    return s


def load_plan(source: str | os.PathLike[str] | dict[str, Any]) -> Plan:
    """Read and validate a plan from a YAML file path or a mapping; raises :class:`PlanError`."""
    if isinstance(source, dict):
        return _validate(source, "<plan>", {})
    path = Path(source)
    if not path.is_file():
        raise PlanError(f"plan file {path} not found; pass --plan with a YAML plan (see rigcal capture --help)")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise PlanError(f"plan file {path}: byte {e.start} is not UTF-8; a plan is YAML text") from None
    except OSError as e:
        raise PlanError(f"plan file {path} cannot be read ({e.strerror or e})") from None
    data, lines = _compose(text, str(path))
    plan = _validate(data, str(path), lines)
    plan.target = _beside(plan.target, path.parent)
    return plan


def _beside(target: str | dict[str, Any] | None, folder: Path) -> str | dict[str, Any] | None:
    """A relative target file name as the path beside the plan that names it (a plan is read
    from wherever it lives, not from the working folder), whether or not it exists; other
    targets as they are."""
    if not isinstance(target, str) or not target.lower().endswith((".yaml", ".yml")):
        return target
    if Path(target).is_absolute():
        return target
    return str(folder / target)  # missing: the error names the file beside the plan


def parse_plan_text(text: str, source: str = "<plan>") -> Plan:
    """Validate a plan given as YAML text (line numbers in messages refer to ``text``)."""
    data, lines = _compose(text, source)
    return _validate(data, source, lines)


def _validate(data: Any, source: str, lines: dict[tuple, int]) -> Plan:
    c = _Checker(source, lines)
    if not isinstance(data, dict):
        raise c.fail((), f"a plan is a mapping with schema_version and poses; found {type(data).__name__}")
    for k in data:
        if k not in _TOP_KEYS:
            raise c.fail((k,), f"unknown field {k!r}; known fields: {', '.join(sorted(_TOP_KEYS))}")
    ver = data.get("schema_version")
    if ver != PLAN_SCHEMA_VERSION:
        raise c.fail(("schema_version",), f"schema_version must be {PLAN_SCHEMA_VERSION}, found {ver!r}")

    target = data.get("target")
    if target is not None and not isinstance(target, str | dict):
        raise c.fail(("target",), "must be a file name, a short form like chessboard:9x6:0.025, or a mapping")

    camera, controls = None, {}
    cam = data.get("camera")
    if isinstance(cam, str):
        camera = cam
    elif isinstance(cam, dict):
        if not isinstance(cam.get("device"), str):
            raise c.fail(("camera", "device"), "must be a device spec string such as sim:stereo")
        camera = cam["device"]
        controls = cam.get("controls") or {}
        if not isinstance(controls, dict):
            raise c.fail(("camera", "controls"), "must be a mapping of control name to value")
        for k in cam:
            if k not in ("device", "controls"):
                raise c.fail(("camera", k), f"unknown field {k!r}; use device and controls")
    elif cam is not None:
        raise c.fail(("camera",), "must be a device spec string or {device, controls}")

    stage, axes, speeds = None, {}, {}
    driver_axes: dict[str, dict[str, Any]] = {}
    st = data.get("stage")
    if st is not None:
        if isinstance(st, str):
            stage = st
        elif isinstance(st, dict):
            stage = st.get("device")
            if stage is not None and not isinstance(stage, str):
                raise c.fail(("stage", "device"), "must be a device spec string such as sim:turntable")
            for k in st:
                if k not in ("device", "axes"):
                    raise c.fail(("stage", k), f"unknown field {k!r}; use device and axes")
            ax = st.get("axes") or {}
            if not isinstance(ax, dict):
                raise c.fail(("stage", "axes"), "must map axis names to {unit, min, max}")
            for name, spec in ax.items():
                p = ("stage", "axes", name)
                if not isinstance(spec, dict):
                    raise c.fail(p, "must be a mapping {unit, min, max}")
                unit = spec.get("unit")
                if not isinstance(unit, str):
                    raise c.fail((*p, "unit"), f"missing unit ({', '.join(UNITS)})")
                try:
                    check_unit(unit)
                except UnitError as e:
                    raise c.fail((*p, "unit"), str(e)) from None
                lo = c.number(spec, "min", p)
                hi = c.number(spec, "max", p)
                if lo > hi:
                    raise c.fail((*p, "min"), f"min {lo:g} is greater than max {hi:g}")
                if "speed" in spec:
                    speeds[str(name)] = c.number(spec, "speed", p, minimum=1e-12)
                # the controller mapping: checked here so that a typo names its line, not a driver error
                for k in ("scale", "per_microstep"):
                    if k in spec and not c.number(spec, k, p) > 0:
                        raise c.fail((*p, k), f"must be greater than 0, found {spec[k]!r}")
                for k in ("address", "axis"):
                    if k in spec:
                        c.number(spec, k, p, minimum=1, integer=True)
                if "letter" in spec and (not isinstance(spec["letter"], str) or len(spec["letter"]) != 1):
                    raise c.fail((*p, "letter"),
                                 f"must be one controller axis letter such as X, found {spec['letter']!r}")
                for k in spec:
                    if k not in _AXIS_KEYS:
                        raise c.fail((*p, k), f"unknown field {k!r}; use {', '.join(_AXIS_KEYS)}")
                axes[str(name)] = Axis(str(name), unit, lo, hi)
                # what a serial driver needs to map the axis onto its controller, passed on verbatim
                driver_axes[str(name)] = {k: v for k, v in spec.items() if k != "speed"}
        else:
            raise c.fail(("stage",), "must be a device spec string or {device, axes}")

    settle_s = c.number(data, "settle_s", (), default=0.0, minimum=0.0)
    shots = c.number(data, "shots", (), default=1, minimum=1, integer=True)
    repeats = c.number(data, "repeats", (), default=1, minimum=1, integer=True)
    retries = c.number(data, "retries", (), default=0, minimum=0, integer=True)
    grab_s = c.number(data, "grab_s", (), default=0.1, minimum=0.0)
    exposures = _exposures(c, data, ())

    gates = data.get("gates") or {}
    if not isinstance(gates, dict):
        raise c.fail(("gates",), "must be a mapping of gate settings (min_corners, min_sharpness, …)")
    from rigcal.app.capture.gates import GateConfig

    try:
        GateConfig.from_dict(gates)
    except InputError as e:
        raise c.fail(("gates",), str(e)) from e

    if data.get("nominal_baseline_m") is not None:  # null: not stated
        c.number(data, "nominal_baseline_m", (), minimum=1e-9)

    validation = data.get("validation")
    if validation is not None:
        if not isinstance(validation, dict):
            raise c.fail(("validation",), "must be a mapping such as {tolerances: {step_deg: 0.05}}")
        tolerances = validation.get("tolerances")
        if tolerances is not None:
            if not isinstance(tolerances, dict):
                raise c.fail(("validation", "tolerances"), "must map tolerance names to numbers")
            from rigcal.calib.validate import Tolerances

            try:
                Tolerances().updated(tolerances, "tolerances")
            except InputError as e:
                raise c.fail(("validation", "tolerances"), str(e)) from None

    poses = data.get("poses")
    if not isinstance(poses, list) or not poses:
        raise c.fail(("poses",), "must be a non-empty list of poses ({A: 45}) or sweeps ({sweep: {A: [0, 90, 10]}})")
    entries: list[dict[str, Any]] = []
    n_steps = 0
    for i, e in enumerate(poses):
        p = ("poses", i)
        if not isinstance(e, dict) or not e:
            raise c.fail(p, f"pose {i} must be a mapping like {{A: 45}} or {{sweep: {{A: [0, 90, 10]}}}}")
        entry: dict[str, Any] = {}
        for k in _POSE_OPTS & set(e):
            if k == "exposures":
                entry[k] = _exposures(c, e, p)
            else:
                entry[k] = c.number(e, k, p, minimum=1 if k == "shots" else 0.0, integer=k == "shots")
        if "sweep" in e:
            others = set(e) - _POSE_OPTS - {"sweep"}
            if others:
                first = min(others, key=str)
                raise c.fail((*p, first), "a sweep entry takes only sweep, shots, settle_s, exposures")
            sw = e["sweep"]
            if not isinstance(sw, dict) or not sw:
                raise c.fail((*p, "sweep"), "must map axes to [start, stop, step]")
            entry["sweep"] = {}
            for a, triple in sw.items():
                q = (*p, "sweep", a)
                _check_axis(c, q, a, axes, stage)
                if (not isinstance(triple, list) or len(triple) != 3
                        or any(isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x)
                               for x in triple)):
                    raise c.fail(q, f"must be [start, stop, step] numbers, found {triple!r}")
                a0, a1, da = (float(x) for x in triple)
                if da == 0 or (a1 - a0) * da < 0:
                    raise c.fail(q, f"step {da:g} never gets from {a0:g} to {a1:g}; "
                                    "give a non-zero step with the sign of stop - start")
                count = _sweep_count(a0, a1, da)
                if count > MAX_STEPS:
                    raise c.fail(q, f"the sweep from {a0:g} to {a1:g} in steps of {da:g} makes {count} poses, "
                                    f"more than the {MAX_STEPS} allowed; check the step")
                # the values run monotonically from the first to the last: checking both checks all
                last = float(round(a0 + (count - 1) * da, 12))
                _check_limit(c, q, i, a, a0, axes)
                _check_limit(c, q, i, a, last, axes)
                entry["sweep"][str(a)] = [a0, a1, da]
        else:
            axes_given = {k: v for k, v in e.items() if k not in _POSE_OPTS}
            for a, v in axes_given.items():
                q = (*p, a)
                _check_axis(c, q, a, axes, stage)
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise c.fail(q, f"axis target must be a number, found {v!r}")
                _check_limit(c, q, i, a, float(v), axes)
                entry[str(a)] = float(v)
        n_pos = _position_count(entry)
        n_steps += n_pos * len(entry.get("exposures", exposures) or [None]) * int(entry.get("shots", shots))
        if n_steps * repeats > MAX_STEPS:
            raise c.fail(p, f"the plan expands to more than {MAX_STEPS} captures; check the sweep steps")
        entries.append(entry)

    return Plan(target=target, camera=camera, camera_controls=dict(controls), stage=stage, axes=axes,
                speeds=speeds, settle_s=settle_s, shots=int(shots), repeats=int(repeats),
                exposures=exposures, retries=int(retries), gates=dict(gates), entries=entries,
                raw=_plain_dict(data), source=source, grab_s=grab_s, lines=lines, driver_axes=driver_axes)


def nominal_baseline(plan: Any) -> float | None:
    """The baseline (metres) a plan mapping (as session.yaml stores it) states under
    ``nominal_baseline_m``; None when it states none or not a positive number."""
    value = plan.get("nominal_baseline_m") if isinstance(plan, dict) else None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        return None
    return float(value)


def _exposures(c: _Checker, d: dict, path: tuple) -> list[float] | None:
    if "exposures" not in d:
        return None
    v = d["exposures"]
    if (not isinstance(v, list) or not v
            or any(isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) or not x > 0
                   for x in v)):
        raise c.fail((*path, "exposures"), f"must be a non-empty list of positive exposure times (s), found {v!r}")
    return [float(x) for x in v]


def _check_axis(c: _Checker, path: tuple, name: Any, axes: dict[str, Axis], stage: str | None) -> None:
    if axes and name not in axes:
        raise c.fail(path, f"axis {name!r} is not declared under stage.axes ({', '.join(axes)})")
    if stage is None and not axes:
        raise c.fail(path, f"pose moves axis {name!r} but the plan has no stage")


def _check_limit(c: _Checker, path: tuple, entry: int, name: str, value: float, axes: dict[str, Axis]) -> None:
    ax = axes.get(name)
    if ax is not None and not ax.allows(value):
        raise c.fail(path, f"pose {entry} moves {name} to {value:g} {ax.unit}, beyond the soft limits "
                           f"[{ax.min:g}, {ax.max:g}] declared under stage.axes.{name}; nothing was moved")


def _plain_dict(d: Any) -> Any:
    if isinstance(d, dict):
        return {str(k): _plain_dict(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_plain_dict(v) for v in d]
    return d
