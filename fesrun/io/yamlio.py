"""YAML files that remember where each value came from, and a small strict schema for them.

Every user-facing YAML file (protocols, subjects, rig settings) is read here, so that every mistake
is reported the same way, as ``file:line: path = value: what is wrong, what was expected``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import yaml

from ..errors import InputFileError
from ..settings import Key

Path_ = tuple  # a location inside the document, e.g. ("steps", 2, "current_mA")


@dataclass
class Document:
    """A parsed YAML document with the line (1-based) of every mapping key and sequence item."""

    path: str
    data: Any
    lines: dict
    error_type: type = InputFileError
    text: str = ""

    def line(self, where: Path_) -> int | None:
        """Return the line of ``where``, or of its closest enclosing value."""
        where = tuple(where)
        while where and where not in self.lines:
            where = where[:-1]
        return self.lines.get(where, 1)

    def fail(self, where: Path_, message: str):
        """Raise this document's error type for ``where``."""
        raise self.error_type(self.path, self.line(where), message)


def _to_python(node, where, lines, path, error_type):
    lines.setdefault(where, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        out = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                raise error_type(path, key_node.start_mark.line + 1, "mapping keys must be plain names")
            key = key_node.value
            if key in out:
                raise error_type(path, key_node.start_mark.line + 1, f"{format_path(where + (key,))} is given twice")
            lines[where + (key,)] = key_node.start_mark.line + 1
            out[key] = _to_python(value_node, where + (key,), lines, path, error_type)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_to_python(item, where + (i,), lines, path, error_type) for i, item in enumerate(node.value)]
    return _construct_scalar(node)


_scalar_loader = yaml.SafeLoader("")
# YAML 1.1 reads unquoted 1e-10 and 3.0e5 as text (it wants 1.0e-10, 3.0e+5); parameter files are
# full of such numbers, so plain scalars that look like numbers are read as numbers.
_FLOAT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _construct_scalar(node):
    value = _scalar_loader.construct_object(node, deep=True)
    if isinstance(value, str) and node.style is None and _FLOAT.match(value):
        return float(value)
    return value


def load_document(path: str | Path, error_type: type = InputFileError, text: str | None = None) -> Document:
    """Read ``path`` (or ``text``, reported as ``path``) into a :class:`Document`.

    Syntax errors, a missing file and a file that isn't a mapping all raise ``error_type``.
    """
    path = str(path)
    if text is None:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except FileNotFoundError:
            raise error_type(path, None, "file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise error_type(path, None, f"can't read the file: {exc}") from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        raise error_type(path, line, f"YAML syntax error: {exc.problem or exc.context}") from None
    except yaml.YAMLError as exc:
        raise error_type(path, None, f"YAML syntax error: {exc}") from None
    if node is None or (isinstance(node, yaml.ScalarNode) and node.tag.endswith(":null") and not node.value):
        raise error_type(path, 1, "the file is empty")
    if not isinstance(node, yaml.MappingNode):
        raise error_type(path, node.start_mark.line + 1, "the file must be a mapping of names to values")
    lines: dict = {}
    try:
        data = _to_python(node, (), lines, path, error_type)
    except yaml.constructor.ConstructorError as exc:
        mark = exc.problem_mark
        raise error_type(path, mark.line + 1 if mark else None, f"bad value: {exc.problem}") from None
    return Document(path=path, data=data, lines=lines, error_type=error_type, text=text)


def format_path(where: Path_) -> str:
    """Format a location as ``steps[2].current_mA``."""
    out = ""
    for part in where:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


# ---------------------------------------------------------------------------------------------
# A strict schema: every key known, every type and range checked, every message names the value.


def _range_text(key: Key) -> str:
    lo = "-inf" if key.lo is None else f"{key.lo:g}"
    hi = "inf" if key.hi is None else f"{key.hi:g}"
    return f"{'(' if key.lo_open else '['}{lo}, {hi}]"


def _check_number(doc: Document, where: Path_, value: Any, key: Key, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        expected = "a whole number" if integer else "a number"
        doc.fail(where, f"{format_path(where)} = {value!r} is not {expected}" + (f" ({key.help})" if key.help else ""))
    if integer and not float(value).is_integer():
        doc.fail(where, f"{format_path(where)} = {value!r} is not a whole number")
    if not math.isfinite(float(value)):
        doc.fail(where, f"{format_path(where)} = {value!r} is not a finite number")
    low_bad = key.lo is not None and (value <= key.lo if key.lo_open else value < key.lo)
    high_bad = key.hi is not None and value > key.hi
    if low_bad or high_bad:
        doc.fail(where, f"{format_path(where)} = {value:g} is outside {_range_text(key)}"
                        + (f" ({key.help})" if key.help else ""))
    return int(value) if integer else float(value)


def check_value(doc: Document, where: Path_, value: Any, key: Key) -> Any:
    """Return ``value`` checked against ``key``, or raise the document's error."""
    if key.kind == "number":
        return _check_number(doc, where, value, key)
    if key.kind == "int":
        return _check_number(doc, where, value, key, integer=True)
    if key.kind == "bool":
        if not isinstance(value, bool):
            doc.fail(where, f"{format_path(where)} = {value!r} is not true or false")
        return value
    if key.kind == "str":
        if not isinstance(value, str):
            doc.fail(where, f"{format_path(where)} = {value!r} is not text")
        if key.choices and value not in key.choices:
            doc.fail(where, f"{format_path(where)} = {value!r} is not one of {', '.join(key.choices)}")
        return value
    if key.kind == "numbers":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, list):
            doc.fail(where, f"{format_path(where)} = {value!r} is not a list of numbers")
        if len(value) < key.min_items:
            doc.fail(where, f"{format_path(where)} needs at least {key.min_items} value(s), got {len(value)}")
        return [_check_number(doc, where + (i,), v, key) for i, v in enumerate(value)]
    if key.kind == "number_or_name":
        if isinstance(value, str):
            if value not in key.choices:
                doc.fail(where, f"{format_path(where)} = {value!r} is neither a number nor one of "
                                f"{', '.join(key.choices)}")
            return value
        return _check_number(doc, where, value, key)
    if key.kind == "list":
        if not isinstance(value, list) or len(value) < key.min_items:
            doc.fail(where, f"{format_path(where)} must be a list of at least {key.min_items} item(s)")
        return value
    if key.kind == "mapping":
        if not isinstance(value, dict):
            doc.fail(where, f"{format_path(where)} must be a mapping of names to values")
        return value
    raise ValueError(f"unknown schema kind {key.kind!r}")  # a bug in a schema, not user input


def check_mapping(doc: Document, where: Path_, value: Any, keys: list[Key],
                  extra: Callable[[str], bool] | None = None) -> dict:
    """Return the mapping at ``where`` checked against ``keys``, defaults filled in.

    Unknown keys are errors (with the known ones listed), so that a misspelt key never passes
    silently with its default.
    """
    if not isinstance(value, dict):
        doc.fail(where, f"{format_path(where)} must be a mapping of names to values, got {value!r}")
    known = {k.name: k for k in keys}
    for name in value:
        if name not in known and not (extra and extra(name)):
            doc.fail(where + (name,), f"unknown key {format_path(where + (name,))!s}; expected one of: "
                                      f"{', '.join(known)}")
    out = {}
    for key in keys:
        if key.name in value:
            out[key.name] = check_value(doc, where + (key.name,), value[key.name], key)
        elif key.required:
            doc.fail(where, f"{format_path(where + (key.name,))} is missing" + (f" ({key.help})" if key.help else ""))
        else:
            out[key.name] = key.default
    return out
