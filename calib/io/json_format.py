"""rigcal's calibration as JSON: the calibration.yaml content, key for key.

Floats are written with ``repr`` (``json`` does so) and read back bit for bit. JSON has no NaN:
undetermined statistics are ``null`` as in calibration.yaml, and a NaN or infinity anywhere
else (inside ``extra``) is refused with its key path rather than written as invalid JSON.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

from ..calibration import Calibration
from ..errors import FileFormatError
from . import fields as F
from .atomic import atomic_write_text
from .calibration_yaml import calibration_from_dict, calibration_to_dict
from .yamlsafe import MAX_YAML_BYTES, load_json, read_text


def calibration_json(cal: Calibration) -> str:
    """The JSON text of ``cal`` (two-space indent, keys in calibration.yaml order)."""
    d = calibration_to_dict(cal)
    calibration_from_dict(d)
    _check_finite(d, "")
    return json.dumps(d, indent=2, allow_nan=False) + "\n"


def write_json(cal: Calibration, path: str | os.PathLike[str]) -> None:
    """Write ``cal`` as JSON, atomically."""
    atomic_write_text(path, calibration_json(cal))


def read_json(path: str | os.PathLike[str]) -> Calibration:
    """Read a calibration written by :func:`write_json`; FileFormatError names file and key."""
    text = read_text(path)
    try:
        return calibration_from_json(text)
    except FileFormatError as e:
        raise FileFormatError(f"{path}: {e}") from None


def calibration_from_json(text: str) -> Calibration:
    if len(text) > MAX_YAML_BYTES:
        raise FileFormatError(f"{len(text)} characters is too large for a calibration file")
    # the budgets of calib/io/yamlsafe: nesting depth, integer digits, no NaN or Infinity
    d = load_json(text, "")
    return calibration_from_dict(d)


def looks_like_json(text: str) -> bool:
    return text.lstrip().startswith("{")


def _check_finite(v: Any, path: str) -> None:
    if isinstance(v, float) and not math.isfinite(v):
        raise FileFormatError(f"{path}: JSON cannot hold {v}; store it as null or text")
    if isinstance(v, dict):
        for k, x in v.items():
            _check_finite(x, F.join(path, k))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _check_finite(x, F.join(path, i))


__all__ = ["calibration_json", "calibration_from_json", "read_json", "write_json", "looks_like_json"]
