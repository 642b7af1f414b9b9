"""Which captured poses of a session count: the one rule that calibrate, validate, report and the
desktop program apply alike.

A pose counts when its last record in ``poses.jsonl`` passed its gates (``ok``) and every one of
its frames is whole (present, not empty, not truncated). Every other pose is left out with its
reason. Stage positions are returned in SI (radians for rotary axes, metres for linear ones),
converted once from the units the plan gives its axes (``rigcal.calib.units``); an axis the plan
does not describe is taken as degrees when its name is ``A``…``C`` and as millimetres otherwise,
as plans without a ``stage.axes`` block have always meant.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rigcal.app.capture.session import PoseRecord, Session
from rigcal.calib.errors import InputError
from rigcal.calib.units import UnitError, check_unit, to_si

#: axis names that mean a rotary axis when the plan gives no unit (GRBL/CNC convention)
ROTARY_NAMES = ("A", "B", "C")


@dataclass(frozen=True)
class View:
    """One pose that counts: its record, and its commanded and reported stage positions in SI."""

    record: PoseRecord
    commanded_si: dict[str, float]
    reported_si: dict[str, float]

    @property
    def name(self) -> str:
        """The view's name in detections and calibrations: the pose index as text."""
        return str(self.record.index)


@dataclass
class SelectedViews:
    """The poses that count (``views``, in capture order), those left out (``excluded``: pose
    index -> reason), and each stage axis' unit as the plan gives it (``units``)."""

    session: Session
    views: list[View]
    excluded: dict[int, str] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return [v.name for v in self.views]

    def commanded_si(self, axis: str) -> dict[str, float]:
        """View name -> commanded position of ``axis`` in SI, for the views that commanded it."""
        return {v.name: v.commanded_si[axis] for v in self.views if axis in v.commanded_si}

    def summary(self) -> dict[str, Any]:
        return {"views": len(self.views), "excluded": {str(k): v for k, v in self.excluded.items()}}


def axis_units(meta: dict[str, Any]) -> dict[str, str]:
    """Axis name -> unit from a session's stored plan (``plan.stage.axes``); UnitError for a unit
    outside the closed set."""
    plan = meta.get("plan") if isinstance(meta.get("plan"), dict) else {}
    stage = plan.get("stage") if isinstance(plan.get("stage"), dict) else {}
    axes = stage.get("axes") if isinstance(stage.get("axes"), dict) else {}
    out = {}
    for name, spec in axes.items():
        unit = spec.get("unit") if isinstance(spec, dict) else None
        if unit is not None:
            try:
                out[str(name)] = check_unit(str(unit))
            except UnitError as e:
                raise InputError(f"session plan, stage axis {name}: {e}") from None
    return out


def unit_of(axis: str, units: dict[str, str]) -> str:
    """The unit of ``axis``: the plan's, else degrees for A/B/C and millimetres otherwise."""
    return units.get(axis) or ("deg" if axis in ROTARY_NAMES else "mm")


def select_views(session: Session) -> SelectedViews:
    """The poses of ``session`` that count, in capture order, with their positions in SI."""
    units = axis_units(session.meta)
    views: list[View] = []
    excluded: dict[int, str] = {}
    for rec in session.records():  # one record per pose: the last line written for it
        if not rec.ok:
            failed = rec.gates.get("failed") if isinstance(rec.gates.get("failed"), list) else []
            excluded[rec.index] = "failed its gates" + (f" ({'; '.join(map(str, failed))})" if failed else "")
            continue
        problem = session.frame_problem(rec)
        if problem is not None:
            excluded[rec.index] = problem
            continue
        views.append(View(rec, {a: to_si(v, unit_of(a, units)) for a, v in rec.commanded.items()},
                          {a: to_si(v, unit_of(a, units)) for a, v in rec.reported.items()}))
    return SelectedViews(session, views, excluded, units)
