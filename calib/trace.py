"""The trace protocol: how solvers make every stage visible without knowing who watches.

``app/output/recording.py`` implements it on rerun, the GUI for progress; the default does nothing.
Conventions for ``stage`` payloads (all optional, arrays as numpy):

- ``camera``: camera name (``"cam0"``); ``view``: view index or name;
- ``q`` (N, 2) pixels, ``p`` (N, 3) points in metres, ``ids`` (N,);
- ``T`` (4, 4) a transform, with ``frame`` naming it (``"cam0/board/3"``);
- ``residuals`` (N, 2) pixels; ``image`` (H, W) or (H, W, 3) uint8; any other key is logged as is.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class Trace(Protocol):
    def stage(self, name: str, **data: Any) -> None:
        """Record that the solver reached stage ``name`` (e.g. ``"bundle/init"``) with its data."""

    def scalar(self, name: str, value: float, step: int) -> None:
        """Record one value of a series (``"bundle/cost"`` per iteration ``step``)."""

    def progress(self, done: int, total: int, message: str = "") -> None:
        """Report progress of long work (``done`` of ``total`` units)."""

    def cancelled(self) -> bool:
        """True when the user asked to stop; solvers check it between iterations."""


class NullTrace:
    """The default trace: records nothing, never cancels."""

    def stage(self, name: str, **data: Any) -> None:
        pass

    def scalar(self, name: str, value: float, step: int) -> None:
        pass

    def progress(self, done: int, total: int, message: str = "") -> None:
        pass

    def cancelled(self) -> bool:
        return False


NULL_TRACE = NullTrace()
