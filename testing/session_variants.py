"""Copies of a captured session rewritten as a bench would have written them: a stage driven in
radians, a pose whose gates failed, tolerances in the plan (for the service and parity tests)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import yaml


def session_variant(src: Path, dst: Path, *, unit: str = "deg", failed_pose: int | None = None,
                    tolerances: dict[str, Any] | None = None, results: bool = True) -> Path:
    """Copy the session ``src`` to ``dst``: with ``unit="rad"`` its stage axis A in radians (the
    plan's unit, limits and poses, and every record's commanded and reported positions); with
    ``failed_pose`` that pose's record marked as failed by its gates; with ``tolerances`` those
    in the plan (``validation.tolerances``, as people write them); without ``results`` no
    calibration."""
    shutil.copytree(src, dst, ignore=None if results else shutil.ignore_patterns("results"))
    meta = yaml.safe_load((dst / "session.yaml").read_text())
    plan = meta["plan"]
    if unit == "rad":
        plan["stage"]["axes"]["A"] = {"unit": "rad", "min": -2 * math.pi, "max": 2 * math.pi}
        plan["poses"] = [{"A": math.radians(p["A"])} for p in plan["poses"]]
    if tolerances is not None:
        plan["validation"] = {"tolerances": dict(tolerances)}
    (dst / "session.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    lines = []
    for line in (dst / "poses.jsonl").read_text().splitlines():
        rec = json.loads(line)
        if unit == "rad":
            for where in ("commanded", "reported"):
                rec[where] = {a: math.radians(v) for a, v in (rec.get(where) or {}).items()}
        if rec["index"] == failed_pose:
            rec["ok"] = False
            rec["gates"] = dict(rec["gates"], ok=False, failed=["cam1: 3 corners, fewer than 6"])
        lines.append(json.dumps(rec))
    (dst / "poses.jsonl").write_text("\n".join(lines) + "\n")
    return dst
