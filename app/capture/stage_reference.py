"""What a session remembers about its stage's origin, and the check a resume makes against it.

Poses of one session must refer to one origin: a controller that was power-cycled, reset, given a
new work offset or swapped for another between a capture and its resume reports positions from a
different zero, and the soft limits shift physically with it. The session therefore keeps, in
``session.yaml``:

- ``stage_reference``: the stage's :class:`~rigcal.drivers.protocols.StageReference` as last read
  (when the run started, before every move, when it ended);
- ``stage_target``: axis -> machine position (axis unit) the move in flight was going to, or
  absent between moves (``Stage.move_to`` targets are machine positions in every driver: GRBL
  moves with ``G53``, so a work offset never shifts them). A capture killed during a move leaves
  a controller that finishes the move on its own (GRBL, Zaber), so a resume accepts the stage
  there too.

A resume reads ``stage.reference()`` and refuses (:class:`StageReferenceError`) when it differs
from both; ``rigcal capture --resume SESSION --home`` re-references the stage instead and records
the new reference. When both references say "homed" the machine position is not compared: the
homing switches restore the origin, and the stage may have been moved since.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from rigcal.calib.errors import InputError
from rigcal.drivers.protocols import Stage, StageReference

REFERENCE_KEY = "stage_reference"
TARGET_KEY = "stage_target"
#: axis units; a GRBL reports 3 decimals and a geared axis divides them by its scale
TOLERANCE = 0.005


class StageReferenceError(InputError):
    """The stage's origin is not the one the session was captured with; nothing was moved.
    Exit status 2: the operator re-homes (``--home``) or captures a new session."""


def read_reference(stage: Stage | None) -> StageReference | None:
    """``stage.reference()``, or None for no stage or a stage driver without it."""
    f = getattr(stage, "reference", None) if stage is not None else None
    return f() if callable(f) else None


def stored(meta: dict[str, Any]) -> tuple[StageReference | None, dict[str, float] | None]:
    """The reference and the in-flight target stored in a session's ``meta`` (None when absent).
    StageReferenceError when ``session.yaml`` holds something of another shape."""
    raw = meta.get(REFERENCE_KEY)
    if raw is None:
        return None, None
    try:
        ref = StageReference.from_dict(raw)
        target = meta.get(TARGET_KEY)
        tgt = None if target is None else {str(k): float(v) for k, v in dict(target).items()}
    except (TypeError, ValueError, OverflowError) as e:  # OverflowError: an integer beyond a float
        raise StageReferenceError(f"session.yaml: {REFERENCE_KEY}/{TARGET_KEY} is damaged ({e}); "
                                  "resume with --home to re-reference the stage") from None
    return ref, tgt


def changes(before: StageReference, now: StageReference, target: dict[str, float] | None = None) -> list[str]:
    """What differs between the stored reference ``before`` (or the stage at ``target``, the move
    in flight) and ``now``, in words; empty when the stage is where the session left it."""
    if before.homed and now.homed:  # switches restored the origin: positions may differ freely
        before = replace(before, machine_position=dict(now.machine_position))
    found = before.differences(now, TOLERANCE)
    if found and target:
        there = replace(before, machine_position={**before.machine_position, **target})
        if not there.differences(now, TOLERANCE):
            return []
    return found


def refusal(session_path: Any, device: str, found: list[str]) -> StageReferenceError:
    """The error a resume raises when the stage's reference changed (``found``: the changes)."""
    return StageReferenceError(
        f"{device} is not referenced as when {session_path} was captured: {'; '.join(found)}. "
        "Poses before and after would refer to different origins; nothing was moved. Re-home the "
        f"stage and continue with `rigcal capture --resume {session_path} --home` (the poses "
        "captured so far are kept), or capture a new session")


def rehomed_note(device: str, now: StageReference | None, found: list[str]) -> str:
    """What a resume with ``--home`` tells the operator about the new reference."""
    what = f" after {'; '.join(found)}" if found else ""
    if now is not None and now.homed:
        return f"{device} re-homed{what}: machine origin restored by its homing switches"
    return (f"{device} re-referenced{what}, but it has no homing switches: its origin is where the "
            "stage stood when the controller started, which need not be where it was for the poses "
            "captured before; check one of them against the stage")
