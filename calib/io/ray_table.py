"""Ray tables of generic camera models: a YAML header plus an ``.npz`` of arrays.

A generic model (a ray per pixel or per grid node, seed 002) is too large for
calibration.yaml; it is stored as ``<name>.yaml``::

    schema_version: 1
    format: rigcal-ray-table
    table: <name>.npz                 # beside the header
    sha256: 9f2c...                   # of the .npz bytes: header and table belong together
    arrays:
      directions: {dtype: float64, shape: [480, 640, 3]}
      origins: {dtype: float64, shape: [480, 640, 3]}
    header: {model: generic-central, image_size: [640, 480], ...}   # the model's own header

The model side implements :class:`RayTableModel`; this module only stores and checks.
Arrays are numeric (no objects, no pickles); NaN marks a pixel without a ray.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..errors import FileFormatError
from . import fields as F
from .atomic import atomic_write_set
from .yamlsafe import dump_yaml, load_yaml, read_text

SCHEMA_VERSION = 1
_KINDS = "fiub"  # float, signed and unsigned integer, bool


@runtime_checkable
class RayTableModel(Protocol):
    """A camera model stored as a ray table."""

    def ray_table(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(header of plain data, named arrays) that rebuild the model."""

    @classmethod
    def from_ray_table(cls, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> Any:
        """The model from what :meth:`ray_table` returned."""


def write_ray_table(path: str | os.PathLike[str], header: dict[str, Any], arrays: dict[str, np.ndarray]) -> Path:
    """Write ``path`` (YAML header) and ``path`` with suffix ``.npz`` (the arrays); returns the table path.

    The table is written first, so that a header never points to a missing or older table.
    """
    path = Path(path)
    table = path.with_suffix(".npz")
    if table == path:
        raise FileFormatError(f"{path}: the header must not be the .npz itself; name it .yaml")
    described = {}
    clean: dict[str, np.ndarray] = {}
    for name, a in arrays.items():
        a = np.asarray(a)
        if not isinstance(name, str) or not name.isidentifier():
            raise FileFormatError(f"arrays.{name}: array names must be identifiers")
        if a.dtype.kind not in _KINDS:
            raise FileFormatError(f"arrays.{name}: dtype {a.dtype} cannot be stored; use numbers or booleans")
        clean[name] = np.ascontiguousarray(a)
        described[name] = {"dtype": a.dtype.name, "shape": [int(s) for s in a.shape]}
    buf = io.BytesIO()
    np.savez_compressed(buf, **clean)
    data = buf.getvalue()
    doc = {
        "schema_version": SCHEMA_VERSION,
        "format": "rigcal-ray-table",
        "table": table.name,
        "sha256": hashlib.sha256(data).hexdigest(),
        "arrays": described,
        "header": header,
    }
    text = dump_yaml(doc)
    load_yaml(text, str(path))  # the header must be plain data that reads back
    # both or neither; the table is renamed first, so that a header never points to a missing table
    atomic_write_set({table: data, path: text}, f"the ray table {path.name}")
    return table


def read_ray_table(path: str | os.PathLike[str]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(header, arrays) of a ray table; FileFormatError when the pair does not match."""
    path = Path(path)
    try:
        return _read(path)
    except FileFormatError as e:
        raise FileFormatError(f"{path}: {e}") from None


#: Largest ray table read, in bytes of its arrays (a 4000 × 3000 table of float64 rays is 288 MB).
MAX_TABLE_BYTES = 1024 * 1024 * 1024


def _check_array_sizes(data: bytes, name: str) -> None:
    """Refuse a table whose arrays declare more than :data:`MAX_TABLE_BYTES` before any is
    allocated (numpy allocates the declared shape first, so a 1 kB file can ask for terabytes)."""
    import zipfile

    total = 0
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            for info in z.infolist():
                with z.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                total += int(np.prod(shape, dtype=object)) * dtype.itemsize
                if total > MAX_TABLE_BYTES:
                    raise FileFormatError(f"table: {name} declares arrays of more than {MAX_TABLE_BYTES} bytes "
                                          f"({info.filename}: shape {list(shape)})")
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise FileFormatError(f"table: {name} is not a numeric .npz ({' '.join(str(e).split())})") from None


def _read(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    doc = F.mapping(load_yaml(read_text(path), str(path)), "")
    version = F.integer(F.require(doc, "schema_version", ""), "schema_version")
    if version != SCHEMA_VERSION:
        raise FileFormatError(f"schema_version: {version}; this rigcal reads {SCHEMA_VERSION}")
    if doc.get("format") != "rigcal-ray-table":
        raise FileFormatError(f"format: expected rigcal-ray-table, got {F.describe(doc.get('format'))}")
    name = F.text(F.require(doc, "table", ""), "table")
    if Path(name).name != name:
        raise FileFormatError(f"table: {name!r} must be a file name beside the header, not a path")
    table = path.parent / name
    try:
        data = table.read_bytes()
    except OSError as e:
        raise FileFormatError(f"table: {table} cannot be read ({e})") from None
    digest = hashlib.sha256(data).hexdigest()
    if digest != F.text(F.require(doc, "sha256", ""), "sha256"):
        raise FileFormatError(f"sha256: {table.name} does not match its header (it was replaced or damaged)")
    described = F.mapping(F.require(doc, "arrays", ""), "arrays")
    _check_array_sizes(data, table.name)
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (ValueError, OSError) as e:
        raise FileFormatError(f"table: {table.name} is not a numeric .npz ({e})") from None
    if set(arrays) != set(described):
        raise FileFormatError(f"arrays: the header lists {sorted(described)}, the table holds {sorted(arrays)}")
    for k, a in arrays.items():
        want = F.mapping(described[k], F.join("arrays", k))
        shape = [int(s) for s in a.shape]
        if want.get("dtype") != a.dtype.name or want.get("shape") != shape:
            raise FileFormatError(
                f"arrays.{k}: the header says {want.get('dtype')} {want.get('shape')}, "
                f"the table has {a.dtype.name} {shape}"
            )
    return F.mapping(doc.get("header") or {}, "header"), arrays
