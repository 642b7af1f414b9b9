"""The verdict of a calibration as a test reads it back from what rigcal wrote or printed.

``source`` is any of: a path to a calibration.yaml (its ``verdict``, read through
:func:`~rigcal.calib.io.calibration_yaml.read_calibration`, so a stored status that disagrees with
its checks is refused), a :class:`~rigcal.calib.calibration.Calibration`, a
:class:`~rigcal.calib.verdict.Verdict`, a verdict's dict (``status`` and ``checks``), or a
``--json`` summary holding one under ``verdict`` (``rigcal calibrate``) or
``calibration_verdict`` (``rigcal validate``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rigcal.calib.calibration import Calibration
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.calib.verdict import Verdict


def stored_verdict(source: Any) -> Verdict | None:
    """The verdict ``source`` holds (see the module text); None when it holds none."""
    if isinstance(source, Verdict):
        return source
    if isinstance(source, (str, Path)):
        return read_calibration(Path(source)).verdict
    if isinstance(source, Calibration):
        return source.verdict
    if isinstance(source, Mapping):
        if "status" in source and "checks" in source:
            return Verdict.from_dict(dict(source))
        for key in ("verdict", "calibration_verdict"):
            if key in source:
                return None if source[key] is None else Verdict.from_dict(source[key])
        raise KeyError(f"no verdict in a mapping with keys {sorted(source)}")
    raise TypeError(f"no verdict can be read from a {type(source).__name__}")


def _verdict(source: Any) -> Verdict:
    v = stored_verdict(source)
    if v is None:
        raise AssertionError(f"{source!r} carries no verdict")
    return v


def failed_checks(source: Any) -> set[str]:
    """The names (``uncertainty``, ``cross_validation``, …) of the deciding checks that failed."""
    return {c.name for c in _verdict(source).failed}


def failed_labels(source: Any) -> set[str]:
    """The failed deciding checks with their cameras, as the printouts name them
    (``uncertainty[cam0]``, ``cross_validation``)."""
    return {c.label for c in _verdict(source).failed}


def verdict_status(source: Any) -> str:
    """``pass`` or ``fail``, as calibration.yaml stores it."""
    return _verdict(source).status
