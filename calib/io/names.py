"""File names made from names inside a calibration (camera names), kept inside their folder.

A camera name comes from a file rigcal did not write (a ROS ``camera_name``, a Kalibr topic, a
calibration.yaml key), so it may be ``../../x``, ``/etc/x``, hold a NUL byte or start with a
dot. :func:`safe_file_name` turns such a name into one plain file name (no folder part, no
leading dot, printable characters only) or refuses it; every writer that names a file after
a camera goes through it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

from ..errors import InputError

#: characters kept in a file name; everything else becomes "_"
_UNSAFE = re.compile(r"[^A-Za-z0-9_.\-]+")
#: bytes of the longest file name made (most file systems take 255)
MAX_NAME_BYTES = 200
#: names Windows reserves whatever the suffix
_RESERVED = {"con", "prn", "aux", "nul", *(f"com{i}" for i in range(10)), *(f"lpt{i}" for i in range(10))}


class UnsafeNameError(InputError):
    """A name cannot be made into a file name inside its folder."""


def safe_file_name(name: str, what: str = "camera name") -> str:
    """``name`` as a plain file name: folder parts ``.``/``..`` and separators dropped, other
    characters outside ``A-Z a-z 0-9 _ . -`` replaced by ``_``, leading dots removed.

    A name that is already plain is returned unchanged (``left`` stays ``left``); ``../../x``
    becomes ``x``, ``/srv/abs`` becomes ``srv_abs``. A name with nothing left (``..``,
    ``/``, empty), longer than :data:`MAX_NAME_BYTES` or reserved on Windows is refused with
    :class:`UnsafeNameError`.
    """
    if not isinstance(name, str):
        raise UnsafeNameError(f"{what} {name!r}: not text; rename the camera")
    parts = [p for p in re.split(r"[/\\\x00]+", name) if p not in ("", ".", "..")]
    safe = _UNSAFE.sub("_", "_".join(parts)).lstrip(".")
    if not safe.strip("_.-"):
        raise UnsafeNameError(f"{what} {name!r} cannot be a file name; rename the camera (letters, digits, _ . -)")
    if len(safe.encode("utf-8")) > MAX_NAME_BYTES:
        raise UnsafeNameError(f"{what} {name[:40]!r}…: longer than {MAX_NAME_BYTES} characters; rename the camera")
    if safe.split(".")[0].lower() in _RESERVED:
        raise UnsafeNameError(f"{what} {name!r}: {safe!r} is a reserved device name; rename the camera")
    return safe


def safe_file_names(names: Iterable[str], what: str = "camera name") -> dict[str, str]:
    """name -> :func:`safe_file_name` for each name; two names that become one are refused."""
    out: dict[str, str] = {}
    seen: dict[str, str] = {}
    for n in names:
        s = safe_file_name(n, what)
        if s.lower() in seen:  # case-insensitive file systems would merge them too
            raise UnsafeNameError(
                f"{what}s {seen[s.lower()]!r} and {n!r} both become the file name {s!r}; rename one of the cameras"
            )
        seen[s.lower()] = n
        out[n] = s
    return out


__all__ = ["MAX_NAME_BYTES", "UnsafeNameError", "safe_file_name", "safe_file_names"]
