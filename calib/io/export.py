"""An export's files written, all or nothing, and recorded in its :class:`.ExportReport`."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from .atomic import atomic_write_bytes, check_output_folder, write_folder_set
from .convert import ExportReport
from .names import safe_file_names


def write_export_file(report: ExportReport, path: str | os.PathLike[str], data: bytes | str) -> ExportReport:
    """Write ``data`` (bytes, or text as UTF-8) to ``path`` atomically and add it to ``report``."""
    atomic_write_bytes(path, data.encode("utf-8") if isinstance(data, str) else data)
    report.written.append(str(path))
    return report


def write_export_folder(
    report: ExportReport, folder: str | os.PathLike[str], files: Mapping[str, bytes | str], what: str
) -> ExportReport:
    """Write ``files`` (name inside ``folder`` -> content) with :func:`.atomic.write_folder_set`
    and add them to ``report``; ``what`` names the export in errors."""
    report.written.extend(str(p) for p in write_folder_set(folder, files, what))
    return report


def write_per_camera(
    report: ExportReport, out: str | os.PathLike[str], texts: Mapping[str, str], suffix: str, what: str
) -> ExportReport:
    """One camera's text to the file ``out``; several to ``out/<camera><suffix>``, all or nothing.

    File names are the cameras' names made safe (:func:`.names.safe_file_names`: ``../../x`` is
    written as ``out/x<suffix>``, never outside ``out``); a folder ``out`` created here is removed
    again when the files fail.
    """
    out = Path(out)
    if len(texts) == 1:
        return write_export_file(report, out, next(iter(texts.values())))
    check_output_folder(out)
    files = safe_file_names(texts)
    return write_export_folder(report, out, {f"{files[n]}{suffix}": texts[n] for n in texts}, what)
