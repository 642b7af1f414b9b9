"""What the command line says when a command fails: one line, an exit status, never a traceback.

:func:`describe` maps an exception to a :class:`Failure`:

- a :class:`~rigcal.calib.errors.RigcalError`: its own message and exit status;
- ``OSError`` (read-only file system, disk full, a file where a folder should be, ...): the file,
  what is wrong and what to do (:func:`rigcal.calib.io.atomic.output_error`), exit 1 when the
  machine is at fault and 2 when the path given is;
- ``UnicodeDecodeError``: a file that is not UTF-8 text, exit 2;
- ``RecursionError``: input nested too deeply, exit 2; ``MemoryError``: input too large, exit 1;
- rerun's ``RuntimeError("Failed to create file ...")``: the recording cannot be written, exit 1;
- anything else is a bug in rigcal: one line naming the exception, exit 1, and the traceback
  written to ``rigcal-bug-<time>-<pid>.txt`` in the system's temporary folder (``$TMPDIR`` or
  ``/tmp``), whose path the line gives, so that it can be attached to a report. Set
  ``RIGCAL_TRACEBACK=1`` to have such errors raised with their traceback instead.

A message of several lines (a YAML parser's, with its caret line) is folded into one.
"""

from __future__ import annotations

import os
import tempfile
import time
import traceback
from dataclasses import dataclass

#: environment variable that lets unexpected exceptions through with their traceback
TRACEBACK_ENV = "RIGCAL_TRACEBACK"


@dataclass(frozen=True)
class Failure:
    """One failed command: the line to print (without the ``rigcal CMD: error:`` prefix), the exit
    status, the exception's type name, and whether it is a bug (traceback kept in ``report``)."""

    message: str
    exit_status: int
    error_type: str
    bug: bool = False
    report: str | None = None


def one_line(text: str) -> str:
    """``text`` on one line: lines stripped, blank and caret-only lines dropped, joined by "; "."""
    lines = [s.strip() for s in str(text).splitlines()]
    kept = [s for s in lines if s and set(s) - {"^", " "}]
    return "; ".join(kept)


def describe(e: BaseException, keep_report: bool = True) -> Failure:
    """The :class:`Failure` the command line reports for exception ``e`` (see the module text);
    ``keep_report=False`` writes no traceback file for a bug (it is about to be raised)."""
    from rigcal.calib.errors import RigcalError
    from rigcal.calib.io.atomic import output_error

    name = type(e).__name__
    if isinstance(e, RigcalError):
        return Failure(one_line(str(e)) or name, int(e.exit_status), name)
    if isinstance(e, OSError) and str(e.filename or "").startswith("/dev/"):
        return Failure(f"{e.filename}: {e.strerror or one_line(str(e))} — check that the device is connected "
                       "and that you may use it (rigcal devices lists them)", 1, name)
    if isinstance(e, OSError):
        err = output_error(e)
        return Failure(one_line(str(err)), err.exit_status, name)
    if isinstance(e, UnicodeDecodeError):
        byte = e.object[e.start:e.start + 1].hex() if isinstance(e.object, bytes | bytearray) else "?"
        return Failure(f"a file is not {e.encoding.upper()} text (byte 0x{byte} at position {e.start}) — "
                       "save it as UTF-8", 2, name)
    if isinstance(e, RecursionError):
        return Failure("the input is nested too deeply to read — flatten it (a file of lists in lists "
                       "thousands deep is not a rigcal file)", 2, name)
    if isinstance(e, MemoryError):
        return Failure("out of memory — the input is too large for this machine; give a smaller one", 1, name)
    if isinstance(e, RuntimeError) and "Failed to create file" in str(e):
        return Failure(f"the recording cannot be written ({one_line(str(e))}) — write it to another folder or disk",
                       1, name)
    report = _write_report(e) if keep_report else None
    where = f"the traceback in {report}" if report else "the traceback printed below"
    text = one_line(str(e))
    return Failure(f"unexpected {name}{': ' + text if text else ''} — this is a bug; please report it with {where}",
                   1, name, bug=True, report=report)


def _write_report(e: BaseException) -> str | None:
    """Write the traceback of ``e`` to a new file in the temporary folder; its path, or None."""
    text = "".join(traceback.format_exception(type(e), e, e.__traceback__))
    try:
        fd, path = tempfile.mkstemp(prefix=f"rigcal-bug-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}-",
                                    suffix=".txt")
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
    except OSError:
        return None
    return path


def let_through() -> bool:
    """True when unexpected exceptions should be raised with their traceback (``RIGCAL_TRACEBACK=1``)."""
    return os.environ.get(TRACEBACK_ENV, "") not in ("", "0")


__all__ = ["TRACEBACK_ENV", "Failure", "describe", "let_through", "one_line"]
