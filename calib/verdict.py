"""The verdict of a result: a list of checks, each with its value, limit, unit and the action that
fixes it, and one line a technician acts on (``TRUSTWORTHY`` / ``NOT TRUSTWORTHY: …``).

Every calibration carries one (``Calibration.verdict``, written to calibration.yaml under
``verdict``); the command line, ``--json``, the report, the desktop program and the recording
show it as it is stored. A method adds checks of its own (hand-eye residual, Tsai's single
view, …) in ``Calibration.checks``; :func:`rigcal.calib.assess.assess_calibration` adds the
checks every calibration gets (fit, whole-image uncertainty, identifiability, cross-validation,
conversion loss) and builds the verdict.

A check passes when ``value <= limit`` unless it says otherwise (``passed`` is stored, not
re-derived, because some checks compare the other way or are a flag). A check that could not be
computed is not a pass: it is stored with ``passed=False`` and says why, unless it is
``advisory`` (shown, never deciding).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any

from .errors import FileFormatError

#: the one-line states
TRUSTWORTHY = "TRUSTWORTHY"
NOT_TRUSTWORTHY = "NOT TRUSTWORTHY"


@dataclass(frozen=True)
class VerdictCheck:
    """One figure of a verdict.

    ``name``: a short identifier (``fit``, ``uncertainty``, ``identifiability``,
    ``cross_validation``, ``conversion_loss``, ``handeye_residual``, …); ``camera``: the camera it
    is about (None: the whole rig); ``value`` and ``limit`` in ``unit`` (``px``, ``ratio``,
    ``sigma``, ``%``, …; NaN when the figure could not be computed); ``passed``; ``detail``: one
    sentence of what was measured (where the worst value is, which parameter, which views);
    ``action``: what the technician captures or changes to fix it (empty when passed);
    ``advisory``: shown but never deciding the verdict.
    """

    name: str
    value: float
    limit: float
    unit: str
    passed: bool
    detail: str
    action: str = ""
    camera: str | None = None
    advisory: bool = False

    @property
    def label(self) -> str:
        """``name`` with its camera, as the printouts name the check (``uncertainty[cam1]``)."""
        return self.name if self.camera is None else f"{self.name}[{self.camera}]"

    def brief(self) -> str:
        """The check in a few words for the one-line verdict: its label and value against the limit,
        or what stopped it from being computed."""
        if not math.isfinite(self.value):
            return f"{self.label} {self.detail}"
        return f"{self.label} {_fmt(self.value, self.unit)} (limit {_fmt(self.limit, self.unit)})"

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "camera": self.camera, "value": _num(self.value),
                               "limit": _num(self.limit), "unit": self.unit, "pass": bool(self.passed),
                               "detail": self.detail, "action": self.action}
        if self.advisory:
            out["advisory"] = True
        return out

    @classmethod
    def from_dict(cls, d: Any, path: str = "verdict.checks") -> VerdictCheck:
        if not isinstance(d, dict):
            raise FileFormatError(f"{path}: a check is a mapping, got {type(d).__name__}")
        try:
            cam = d.get("camera")
            return cls(name=str(d["name"]), value=_float(d.get("value")), limit=_float(d.get("limit")),
                       unit=str(d.get("unit", "")), passed=bool(d["pass"]), detail=str(d.get("detail", "")),
                       action=str(d.get("action", "")), camera=None if cam is None else str(cam),
                       advisory=bool(d.get("advisory", False)))
        except KeyError as e:
            raise FileFormatError(f"{path}: a check needs {e.args[0]!r}") from None
        except (TypeError, ValueError) as e:
            raise FileFormatError(f"{path}: {e}") from None


@dataclass
class Verdict:
    """The checks of one result and what they add up to: ``passed`` when every deciding check passed
    (and there is at least one)."""

    checks: list[VerdictCheck] = field(default_factory=list)

    @property
    def deciding(self) -> list[VerdictCheck]:
        return [c for c in self.checks if not c.advisory]

    @property
    def failed(self) -> list[VerdictCheck]:
        return [c for c in self.deciding if not c.passed]

    @property
    def passed(self) -> bool:
        return bool(self.deciding) and not self.failed

    @property
    def status(self) -> str:
        """``pass`` or ``fail``, as calibration.yaml stores it."""
        return "pass" if self.passed else "fail"

    def line(self) -> str:
        """The one line the command line prints: ``TRUSTWORTHY`` (with the deciding figures) or
        ``NOT TRUSTWORTHY: <each failed check>; <what to do>``."""
        if not self.deciding:
            return f"{NOT_TRUSTWORTHY}: no check could be made of this result"
        if self.passed:
            return TRUSTWORTHY
        reasons = "; ".join(c.brief() for c in self.failed)
        actions: list[str] = []
        for c in self.failed:
            if c.action and c.action not in actions:
                actions.append(c.action)
        return f"{NOT_TRUSTWORTHY}: {reasons}" + (f" — {'; '.join(actions)}" if actions else "")

    def table(self) -> str:
        """The checks as aligned text lines (label, value, limit, PASS/FAIL), for the printout."""
        rows = [(c.label, _fmt(c.value, c.unit), _fmt(c.limit, c.unit),
                 ("pass" if c.passed else "FAIL") + (" (advisory)" if c.advisory else "")) for c in self.checks]
        if not rows:
            return ""
        w = [max(len(r[i]) for r in rows) for i in range(3)]
        return "\n".join(f"{a:<{w[0]}}  {b:>{w[1]}}  limit {c:>{w[2]}}  {d}" for a, b, c, d in rows)

    def with_checks(self, more: Iterable[VerdictCheck]) -> Verdict:
        return replace(self, checks=[*self.checks, *more])

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status, "line": self.line(), "checks": [c.to_dict() for c in self.checks]}

    @classmethod
    def from_dict(cls, d: Any, path: str = "verdict") -> Verdict:
        if not isinstance(d, dict):
            raise FileFormatError(f"{path}: a verdict is a mapping with 'status' and 'checks'")
        checks = d.get("checks") or []
        if not isinstance(checks, list):
            raise FileFormatError(f"{path}.checks: a list of checks, got {type(checks).__name__}")
        v = cls([VerdictCheck.from_dict(c, f"{path}.checks[{i}]") for i, c in enumerate(checks)])
        status = d.get("status")
        if status not in ("pass", "fail"):
            raise FileFormatError(f"{path}.status: 'pass' or 'fail', got {status!r}")
        if status != v.status:
            raise FileFormatError(f"{path}.status says {status} but its checks say {v.status}")
        return v


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _float(x: Any) -> float:
    return float("nan") if x is None else float(x)


def _fmt(x: float, unit: str) -> str:
    if not math.isfinite(x):
        return "n/a"
    s = f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"
    return f"{s} {unit}".rstrip()
