"""YAML (and JSON) in and out with safe loaders and budgets, and exact floats.

Every YAML file the product reads goes through :func:`load_yaml` (or :func:`load_yaml_lines`,
which also keeps each node's line). The composer refuses, before anything is built and so
before any RecursionError, MemoryError or hang: anchors and aliases (no file of ours uses
them; an alias bomb would expand into gigabytes), nesting deeper than :data:`MAX_DEPTH`,
scalars longer than :data:`MAX_SCALAR_CHARS`, integers of more than :data:`MAX_INT_DIGITS`
digits, mapping keys that are not scalars, NUL and other control characters, and tags other
than the plain YAML types. Every refusal is one :class:`FileFormatError` line naming the file,
the line and the key path. Writing uses the safe dumper with Python's shortest round-trip float
representation (``repr``), so that every float reads back bit for bit.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from ..errors import FileFormatError

#: Larger files are refused: calibration files are kilobytes, ray tables live in .npz files.
MAX_YAML_BYTES = 64 * 1024 * 1024
#: Deepest nesting of mappings and lists (our files nest 5 levels at most).
MAX_DEPTH = 64
#: Longest scalar, in characters.
MAX_SCALAR_CHARS = 1024 * 1024
#: Most digits of an integer (a 64-bit integer has 20; Python refuses to parse beyond 4300).
MAX_INT_DIGITS = 100

_INT_TAG = "tag:yaml.org,2002:int"
#: Tags a file may carry explicitly (``!!str 1``); others (``!!python/...``, ``!!binary``,
#: ``!!timestamp``, ``!!set``, local ``!foo``) are refused by name.
_PLAIN_TAGS = {f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null", "seq", "map")}
_CONTROL = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f\ufffe\uffff]")


def _key_path(path: list[Any]) -> str:
    s = ""
    for p in path:
        s += f"[{p}]" if isinstance(p, int) else (f".{p}" if s else str(p))
    if len(s) > 80:  # a path 60 levels deep says nothing more than its end
        s = "..." + s[-77:]
    return s or "top level"


class _BudgetLoader(yaml.SafeLoader):
    """The safe loader whose composer enforces the budgets of this module on every node."""

    def __init__(self, text: str, source: str) -> None:
        super().__init__(text)
        self.source = source
        self._path: list[Any] = []
        self._node: Any = None  # the node being constructed, for the line of a constructor's error

    # The scanner's cost grows with the square of the flow nesting (it keeps a possible simple
    # key per level and walks them all for each token), so depth is refused there too, as the
    # bracket or the indentation opens, before the composer ever sees the node.
    def fetch_flow_collection_start(self, TokenClass: Any) -> None:
        if self.flow_level >= MAX_DEPTH:
            raise self._refuse(self.get_mark(), f"nested more than {MAX_DEPTH} levels deep")
        super().fetch_flow_collection_start(TokenClass)

    def add_indent(self, column: int) -> bool:
        if len(self.indents) >= MAX_DEPTH:
            raise self._refuse(self.get_mark(), f"nested more than {MAX_DEPTH} levels deep")
        return super().add_indent(column)

    def construct_object(self, node: Any, deep: bool = False) -> Any:
        self._node = node
        return super().construct_object(node, deep=deep)

    def value_error(self, e: BaseException) -> FileFormatError:
        """A constructor's ValueError (``2001-13-45`` read as a date, ...) as one line."""
        line = f"line {self._node.start_mark.line + 1}: " if self._node is not None else ""
        return FileFormatError(f"{self.source}: {line}{self._node.value if self._node is not None else ''!r} "
                               f"cannot be read ({' '.join(str(e).split())}); quote it")

    def _refuse(self, mark: Any, what: str) -> FileFormatError:
        line = f"line {mark.line + 1}: " if mark is not None else ""
        return FileFormatError(f"{self.source}: {line}{_key_path(self._path)}: {what}")

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            name = getattr(event, "anchor", None)
            raise self._refuse(event.start_mark, f"YAML anchors and aliases (&{name} / *{name}) are not "
                                                 "allowed in rigcal's files; write the values out")
        tag = getattr(event, "tag", None)
        if tag is not None and tag != "!":
            if tag not in _PLAIN_TAGS:
                raise self._refuse(event.start_mark, f"the YAML tag {tag} is not allowed; write a plain "
                                                     "number, text, list or mapping")
        if isinstance(event, yaml.MappingStartEvent | yaml.SequenceStartEvent) and len(self._path) >= MAX_DEPTH:
            raise self._refuse(event.start_mark, f"nested more than {MAX_DEPTH} levels deep")
        return super().compose_node(parent, index)

    def compose_scalar_node(self, anchor: Any) -> Any:
        event = self.peek_event()
        if len(event.value) > MAX_SCALAR_CHARS:
            raise self._refuse(event.start_mark, f"a value of {len(event.value)} characters is longer than "
                                                 f"the {MAX_SCALAR_CHARS} allowed")
        bad = _CONTROL.search(event.value)
        if bad:
            raise self._refuse(event.start_mark, f"control character U+{ord(bad.group()):04X} in a value; "
                                                 "remove it")
        node = super().compose_scalar_node(anchor)
        if node.tag == _INT_TAG:
            digits = sum(ch.isdigit() for ch in node.value)
            if digits > MAX_INT_DIGITS:
                raise self._refuse(node.start_mark, f"an integer of {digits} digits; at most {MAX_INT_DIGITS} "
                                                    "are allowed")
        return node

    def _start_collection(self, node_class: type[yaml.CollectionNode]) -> Any:
        """An empty ``node_class`` node from the start event, its tag resolved as PyYAML does."""
        start = self.get_event()
        tag = start.tag
        if tag is None or tag == "!":
            tag = self.resolve(node_class, None, start.implicit)
        return node_class(tag, [], start.start_mark, None, flow_style=start.flow_style)

    def compose_sequence_node(self, anchor: Any) -> Any:
        node = self._start_collection(yaml.SequenceNode)
        index = 0
        while not self.check_event(yaml.SequenceEndEvent):
            self._path.append(index)
            node.value.append(self.compose_node(node, index))
            self._path.pop()
            index += 1
        node.end_mark = self.get_event().end_mark
        return node

    def compose_mapping_node(self, anchor: Any) -> Any:
        node = self._start_collection(yaml.MappingNode)
        while not self.check_event(yaml.MappingEndEvent):
            event = self.peek_event()
            if not isinstance(event, yaml.ScalarEvent | yaml.AliasEvent):
                raise self._refuse(event.start_mark, "a key that is a list or mapping; keys must be "
                                                     "plain names or numbers")
            key = self.compose_node(node, None)
            self._path.append(key.value)
            value = self.compose_node(node, key)
            self._path.pop()
            node.value.append((key, value))
        node.end_mark = self.get_event().end_mark
        return node


def _one_line(e: BaseException, source: str, text: str) -> FileFormatError:
    """A YAML or construction error as one FileFormatError line (PyYAML's own messages span 4-7)."""
    mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
    if mark is None and isinstance(e, yaml.reader.ReaderError):
        line = text.count("\n", 0, max(0, e.position)) + 1
        return FileFormatError(f"{source}: line {line}: character #x{e.character:04x} is not allowed in YAML")
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    problem = getattr(e, "problem", None) or str(e)
    context = getattr(e, "context", None)
    if context and getattr(e, "problem", None):
        problem = f"{context}: {problem}"
    problem = " ".join(str(problem).split())
    return FileFormatError(f"{source}: {where}not valid YAML ({problem})")


def _check_size(text: str, source: str) -> None:
    pre = f"{source}: " if source else ""
    if not isinstance(text, str):
        raise FileFormatError(f"{pre}expected text, got {type(text).__name__}")
    if len(text) > MAX_YAML_BYTES:
        raise FileFormatError(f"{pre}{len(text)} characters is too large (at most {MAX_YAML_BYTES})")
    nul = text.find("\x00")
    if nul >= 0:
        raise FileFormatError(f"{pre}line {text.count(chr(10), 0, nul) + 1}: a NUL byte; this is not a text file")


def load_yaml(text: str, source: str) -> Any:
    """Parse YAML ``text`` (from ``source``, named in errors) within this module's budgets."""
    return _with_loader(text, source, lambda loader: loader.get_single_data())


def load_yaml_lines(text: str, source: str) -> tuple[Any, dict[tuple, int]]:
    """Like :func:`load_yaml`, also returning the line (1-based) of every node by its key path
    (a tuple of keys and list indices, ``()`` for the top). A key given twice in one mapping
    is refused (a plan with two ``poses:`` would silently lose one)."""
    lines: dict[tuple, int] = {}

    def read(loader: _BudgetLoader) -> Any:
        def build(n: yaml.Node, path: tuple) -> Any:
            lines[path] = n.start_mark.line + 1
            if isinstance(n, yaml.MappingNode):
                loader.flatten_mapping(n)
                out: dict[Any, Any] = {}
                for kn, vn in n.value:
                    k = loader.construct_object(kn, deep=True)
                    if k in out:
                        raise FileFormatError(f"{source}: line {kn.start_mark.line + 1}: key {k!r} appears twice")
                    out[k] = build(vn, (*path, k))
                return out
            if isinstance(n, yaml.SequenceNode):
                return [build(v, (*path, i)) for i, v in enumerate(n.value)]
            return loader.construct_object(n, deep=True)

        node = loader.get_single_node()
        return None if node is None else build(node, ())

    return _with_loader(text, source, read), lines


def _with_loader(text: str, source: str, read: Callable[[_BudgetLoader], Any]) -> Any:
    """``read`` run on a budget loader of ``text``; its errors as one-line FileFormatErrors."""
    _check_size(text, source)
    try:
        loader = _BudgetLoader(text, source)
    except yaml.YAMLError as e:  # the reader refuses a control character before parsing
        raise _one_line(e, source, text) from None
    try:
        return read(loader)
    except yaml.YAMLError as e:
        raise _one_line(e, source, text) from None
    except (ValueError, TypeError, AttributeError, OverflowError) as e:
        raise loader.value_error(e) from None
    finally:
        loader.dispose()


def _refuse_int(digits: str) -> int:
    if len(digits.lstrip("-")) > MAX_INT_DIGITS:
        raise FileFormatError(f"an integer of {len(digits)} digits; at most {MAX_INT_DIGITS} are allowed")
    return int(digits)


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def load_json(text: str, source: str, *, allow_nan: bool = False) -> Any:
    """Parse JSON ``text`` within this module's budgets (size, nesting depth, integer digits);
    every refusal one FileFormatError line naming ``source``."""
    pre = f"{source}: " if source else ""
    _check_size(text, source)
    depth = 0
    for m in re.finditer(r"[\[\]{}]", _JSON_STRING.sub('""', text)):
        depth += 1 if m.group() in "[{" else -1
        if depth > MAX_DEPTH:
            raise FileFormatError(f"{pre}nested more than {MAX_DEPTH} levels deep")

    def no_constant(name: str) -> Any:
        raise FileFormatError(f"{name} is not a number this file may hold")

    try:
        if allow_nan:
            return json.loads(text, parse_int=_refuse_int)
        return json.loads(text, parse_int=_refuse_int, parse_constant=no_constant)
    except json.JSONDecodeError as e:
        raise FileFormatError(f"{pre}line {e.lineno}, column {e.colno}: not valid JSON ({e.msg})") from None
    except FileFormatError as e:
        raise FileFormatError(f"{pre}{e}") from None
    except (ValueError, RecursionError) as e:
        raise FileFormatError(f"{pre}not valid JSON ({' '.join(str(e).split())})") from None


class _Dumper(yaml.SafeDumper):
    """The safe dumper without anchors: a value shared twice is written twice."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def plain_data(v: Any) -> Any:
    """Plain Python for YAML and JSON: numpy arrays and scalars to lists and numbers, tuples to
    lists, paths to POSIX text, mapping keys to text; everything else as it is."""
    import numpy as np

    if isinstance(v, dict):
        return {str(k): plain_data(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [plain_data(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, Path):
        return v.as_posix()
    return v


def dump_yaml(data: Any) -> str:
    """YAML text of plain data (dicts, lists, str, int, float, bool, None), keys in given order.

    Lists and mappings of scalars are written in flow style (``[1.0, 0.0]``, ``{fx: 500.0}``),
    larger ones in block style. PyYAML writes floats with ``repr`` (adding ``.0`` before an
    exponent where YAML 1.1 needs it), which is exact.
    """
    return yaml.dump(data, Dumper=_Dumper, default_flow_style=None, sort_keys=False, allow_unicode=True, width=100)


def read_text(path: str | os.PathLike[str]) -> str:
    """The UTF-8 text of ``path``; FileFormatError when it is missing or unreadable."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise FileFormatError(f"{p}: cannot be read ({e})") from None


def yaml_number(v: Any) -> str:
    """A float as YAML 1.1 and OpenCV both read it back exactly (``repr``, ``.0`` before a bare exponent)."""
    s = repr(float(v))
    if "e" in s and "." not in s:
        s = s.replace("e", ".0e", 1)
    return s


def finite_yaml_number(v: float, what: str) -> str:
    """:func:`yaml_number` of ``v``; FileFormatError naming ``what`` (the format) when ``v`` is not finite."""
    if not math.isfinite(v):
        raise FileFormatError(f"{what}: value {v} is not finite; cannot be written")
    return yaml_number(v)
