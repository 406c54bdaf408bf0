"""YAML files that remember where each value came from, and a small strict schema for them.

Every user-facing YAML file (protocols, subjects, rig settings) is read here, so that every mistake
is reported the same way, as ``file:line: path = value: what is wrong, what was expected``.

Files come from anyone, so reading one is bounded: a regular file of at most MAX_YAML_BYTES
(:mod:`fesrun.io.textfiles`), nested at most MAX_DEPTH deep, expanding (aliases copied) to at most
MAX_VALUES values with at most MAX_ALIASES alias uses, whole numbers within +-MAX_INT. Past any
limit the file is refused like any other mistake, at its line.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..errors import InputFileError
from ..settings import Key
from .textfiles import MIB, read_user_text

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


# ---------------------------------------------------------------------------------------------
# Limits: a file from anyone must not hang fesrun, exhaust its memory or end in a traceback.

MAX_YAML_BYTES = 1 * MIB
"""The largest YAML file read; protocols, subjects and rig files are a few kilobytes."""

MAX_DEPTH = 64
"""The deepest nesting of mappings and lists (the top mapping is level 1). Real files nest a few
levels; the limit keeps PyYAML's recursive composer and our conversion far from Python's stack limit."""

MAX_ALIASES = 200
"""The most alias uses (``*name``) while expanding a document, nested ones counted at each use."""

MAX_VALUES = 100_000
"""The most values (mappings, lists and scalars) a document may expand to: aliases copy their anchor's
value, so a few lines of nested aliases ("billion laughs") could otherwise expand to billions."""

MAX_INT = 2**63
"""The largest magnitude of a whole number in a file (about 9.2e18, the 64-bit range): no setting
needs more, and a longer one would reach code that assumes a number fits a float or an int64."""

_MAX_INT_TEXT = 100
"""An integer scalar longer than this is out of range without parsing it (``0b`` + 64 digits with
separators fits): PyYAML's base-60 ``1:2:3`` ints are computed in time quadratic in their length."""

_INT_TAG = "tag:yaml.org,2002:int"
_FLOAT_TAG = "tag:yaml.org,2002:float"


class _Refused(Exception):
    """A limit of this module was hit at ``line`` (1-based, or None); ``message`` says which."""

    def __init__(self, line: int | None, message: str):
        super().__init__(message)
        self.line, self.message = line, message


def _line(node: yaml.Node) -> int:
    """The 1-based line where ``node`` starts."""
    return node.start_mark.line + 1


def _too_deep() -> str:
    return f"nested deeper than {MAX_DEPTH} levels"


def _too_many_values() -> str:
    return f"the document expands to more than {MAX_VALUES} values (aliases copy their anchor's value)"


AliasLines = dict  # (id(parent node), item index or id(key node)) -> line of the alias written there


def _child_key(parent: yaml.Node, index: Any) -> tuple[int, int]:
    """The AliasLines key of a child: a list item by its index, a mapping value by its key node."""
    return id(parent), index if isinstance(index, int) else id(index)


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, with limits while composing, and remembering where each alias is written.

    Mappings and lists nested deeper than MAX_DEPTH, and more than MAX_VALUES nodes, are refused
    (:class:`_Refused`) as soon as they are met: PyYAML's composer recurses once per level, so 10 000
    nested ``[`` would end in a RecursionError inside PyYAML, and composing is slow enough (some
    20 us a value) that a document far over MAX_VALUES is better refused before it is all read. An
    alias is composed into its anchor's node, which knows only the anchor's line; ``alias_lines``
    keeps the alias's own.
    """

    def __init__(self, stream: str):
        super().__init__(stream)
        self.alias_lines: AliasLines = {}
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent, index):
        line = self.peek_event().start_mark.line + 1
        if self.check_event(yaml.AliasEvent):
            if parent is not None and index is not None:  # a mapping key is never converted as a value
                self.alias_lines[_child_key(parent, index)] = line
            return super().compose_node(parent, index)
        if parent is None or index is not None:  # not a mapping key: a value, as _Converter counts them
            self._nodes += 1
        if self._nodes > MAX_VALUES:
            raise _Refused(line, _too_many_values())
        if not self.check_event(yaml.SequenceStartEvent, yaml.MappingStartEvent):
            return super().compose_node(parent, index)
        if self._depth >= MAX_DEPTH:
            raise _Refused(line, _too_deep())
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _compose(text: str) -> tuple[yaml.Node | None, AliasLines]:
    """Compose ``text`` into a node graph (an alias is the very node object of its anchor) and its alias lines.

    Raises :class:`_Refused` for nesting deeper than MAX_DEPTH or more than MAX_VALUES nodes, and
    yaml.YAMLError for bad syntax.
    """
    loader = _Loader(text)
    try:
        return loader.get_single_node(), loader.alias_lines
    except RecursionError:  # a safety net: the depth limit should have refused first
        mark = loader.get_mark()
        raise _Refused(mark.line + 1 if mark is not None else 1, _too_deep()) from None
    finally:
        loader.dispose()


class _OutOfRange(_Refused):
    """An integer scalar whose magnitude is above MAX_INT."""


class _Converter:
    """Turns a composed node graph into plain Python values, within MAX_DEPTH, MAX_ALIASES and MAX_VALUES.

    An alias is the very node object of its anchor, so a collection met again while it is still
    being converted (one of its own ancestors) is a recursive alias; the alias uses are the children
    the composer saw written as ``*name`` (``alias_lines``), counted at each expansion of the
    value they sit in. Each alias use is expanded into a fresh copy, so values never share state.
    ``lines`` maps each location to its line, as :class:`Document` keeps it; an alias's location is
    the alias's line, the locations inside its copy the anchor's lines. A limit hit while expanding an
    alias is reported at the line of the outermost alias, the one the user wrote there.
    """

    def __init__(self, path: str, error_type: type, alias_lines: AliasLines):
        self.path, self.error_type, self._alias_lines = path, error_type, alias_lines
        self.lines: dict = {}
        self._open: set[int] = set()      # ids of the collections being converted: the ancestors
        self._expanding: int | None = None  # the line of the outermost alias being expanded, if any
        self._aliases = 0
        self._values = 0

    def convert(self, node: yaml.Node, where: Path_, parent: yaml.Node | None = None, index: Any = None) -> Any:
        """The value of ``node``, at ``where``; ``parent`` and ``index`` find the line of an alias."""
        alias_line = self._alias_lines.get(_child_key(parent, index)) if parent is not None else None
        self.lines.setdefault(where, alias_line or _line(node))
        self._count(where, alias=alias_line is not None)
        if alias_line is None or self._expanding is not None:
            return self._value(node, where)
        self._expanding = alias_line
        try:
            return self._value(node, where)
        finally:
            self._expanding = None

    def _value(self, node: yaml.Node, where: Path_) -> Any:
        if isinstance(node, yaml.ScalarNode):
            return _construct_scalar(node)
        if id(node) in self._open:
            raise self._refused(where, "recursive alias (an anchor used inside itself)")
        if len(where) >= MAX_DEPTH:
            raise self._refused(where, _too_deep())
        self._open.add(id(node))
        try:
            if isinstance(node, yaml.MappingNode):
                return self._mapping(node, where)
            return [self.convert(item, where + (i,), node, i) for i, item in enumerate(node.value)]
        finally:
            self._open.discard(id(node))

    def _refused(self, where: Path_, message: str) -> _Refused:
        """A refusal at the alias being expanded (the line the user wrote), else at ``where``."""
        return _Refused(self._expanding or self.lines[where], message)

    def _count(self, where: Path_, alias: bool) -> None:
        """Count one more value, and one more alias use if it is written as an alias."""
        self._values += 1
        if self._values > MAX_VALUES:
            raise self._refused(where, _too_many_values())
        if alias:
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                raise self._refused(where, f"too many aliases: more than {MAX_ALIASES} uses of anchors "
                                           f"(nested aliases counted at each use)")

    def _mapping(self, node: yaml.MappingNode, where: Path_) -> dict:
        out = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                raise self.error_type(self.path, _line(key_node), "mapping keys must be plain names")
            key = key_node.value
            if key in out:
                raise self.error_type(self.path, _line(key_node), f"{format_path(where + (key,))} is given twice")
            self.lines[where + (key,)] = _line(key_node)
            out[key] = self.convert(value_node, where + (key,), node, key_node)
        return out


_scalar_loader = yaml.SafeLoader("")
# YAML 1.1 reads unquoted 1e-10 and 3.0e5 as text (it wants 1.0e-10, 3.0e+5); parameter files are
# full of such numbers, so plain scalars that look like numbers are read as numbers. (Written so that
# no digit can match two ways: ``\d+\.?\d*`` took time quadratic in the length of a long digit string.)
_FLOAT = re.compile(r"^[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?$")


_OCTAL_1_1 = re.compile(r"[-+]?0[0-9_]+")     # YAML 1.1 reads 040 as octal 32


def _construct_scalar(node: yaml.ScalarNode) -> Any:
    """The Python value of a scalar node: PyYAML's safe rules, plus _FLOAT, plus the integer range.

    YAML 1.1's surprising numbers are refused rather than read: a leading 0 (``040`` is octal 32),
    base 60 (``1:30`` is 90) and a float that underflows to 0 (``1e-400``): in a current limit or
    a gain, a silent misreading is worse than an error.
    """
    text = node.value
    if node.style is None and node.tag in (_INT_TAG, _FLOAT_TAG) and len(text) <= _MAX_INT_TEXT:
        if ":" in text:
            raise _OutOfRange(_line(node), f"{text} would be read as a base-60 number; write the number you mean")
        if _OCTAL_1_1.fullmatch(text):
            raise _OutOfRange(_line(node), f"{text} would be read as an octal number; write it without the "
                                           f"leading 0")
    if node.tag == _INT_TAG:
        return _construct_int(node)
    value = _construct(node)
    if isinstance(value, str) and node.style is None and _FLOAT.match(value):
        value = float(value)
    if isinstance(value, float) and value == 0.0 and re.search(r"[1-9]", text.lower().split("e")[0]):
        raise _OutOfRange(_line(node), f"{text} is too small a number: it would be read as 0")
    return value


def _construct(node: yaml.ScalarNode) -> Any:
    """PyYAML's safe construction of one scalar, forgetting it afterwards (its cache would keep every node)."""
    try:
        return _scalar_loader.construct_object(node, deep=True)
    finally:
        _scalar_loader.constructed_objects.clear()
        _scalar_loader.recursive_objects.clear()


def _construct_int(node: yaml.ScalarNode) -> int:
    """An integer scalar, refused (:class:`_OutOfRange`) if its magnitude is above MAX_INT."""
    text = node.value
    if len(text) <= _MAX_INT_TEXT:
        try:
            value = _construct(node)
        except ValueError:  # e.g. more digits than Python converts
            value = None
        if value is not None and abs(value) <= MAX_INT:
            return value
    shown = text if len(text) <= 20 else text[:20] + "..."
    raise _OutOfRange(_line(node), f"integer {shown} is out of range (whole numbers must be within "
                                   f"+-2**{MAX_INT.bit_length() - 1})")


def parse_scalar(text: str) -> Any:
    """Read one value given on the command line (``--set key=VALUE``) as the same text in a file would be.

    ``3`` is an int, ``1e300``, ``1e-10`` and ``2.5`` are floats (see _FLOAT), ``true`` is a bool,
    ``null`` is None, quotes make text (``'3'`` is ``"3"``), and an integer beyond MAX_INT is refused.
    Text that is not a single YAML scalar (a list, a mapping, bad syntax) is returned unchanged.

    Raises
    ------
    ValueError
        An integer out of range; the message (``integer 123... is out of range ...``) is the one a
        file would get after its ``file:line:``.
    """
    try:
        node, _ = _compose(text)
        if not isinstance(node, yaml.ScalarNode):
            return text
        return _construct_scalar(node)
    except _OutOfRange as exc:
        raise ValueError(exc.message) from None
    except _Refused:  # nested too deep: not a scalar anyway
        return text
    except yaml.YAMLError:
        return text


def load_document(path: str | Path, error_type: type = InputFileError, text: str | None = None) -> Document:
    """Read ``path`` (or ``text``, reported as ``path``) into a :class:`Document`.

    Syntax errors, a missing file, a file that isn't a mapping and a file over any limit of this
    module (MAX_YAML_BYTES, MAX_DEPTH, MAX_ALIASES, MAX_VALUES, MAX_INT; see textfiles for what
    else a file name may point to) all raise ``error_type``.
    """
    path = str(path)
    if text is None:
        text = read_user_text(path, lambda line, message: error_type(path, line, message),
                              limit_bytes=MAX_YAML_BYTES, what="a YAML file")
    try:
        node, alias_lines = _compose(text)
        if node is None or (isinstance(node, yaml.ScalarNode) and node.tag.endswith(":null") and not node.value):
            raise error_type(path, 1, "the file is empty")
        if not isinstance(node, yaml.MappingNode):
            raise error_type(path, _line(node), "the file must be a mapping of names to values")
        converter = _Converter(path, error_type, alias_lines)
        data = converter.convert(node, ())
    except _Refused as exc:
        raise error_type(path, exc.line, exc.message) from None
    except yaml.constructor.ConstructorError as exc:
        mark = exc.problem_mark
        raise error_type(path, mark.line + 1 if mark else None, f"bad value: {exc.problem}") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        raise error_type(path, line, f"YAML syntax error: {exc.problem or exc.context}") from None
    except yaml.YAMLError as exc:
        raise error_type(path, None, f"YAML syntax error: {exc}") from None
    return Document(path=path, data=data, lines=converter.lines, error_type=error_type, text=text)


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


def _as_float(value: float) -> float | None:
    """``float(value)``, or None for an int too large for a float (float() would raise OverflowError)."""
    try:
        return float(value)
    except OverflowError:
        return None


def _number_text(value: float) -> str:
    """``value`` for a message: ``%g``, or an int too large for a float shortened to its first 20 digits."""
    if _as_float(value) is not None:
        return f"{value:g}"
    bits = abs(value).bit_length()
    if bits > 14_000:  # str() refuses ints over 4300 digits
        return f"{'-' if value < 0 else ''}(an integer of about {int(bits * math.log10(2)) + 1} digits)"
    digits = str(value)
    return digits if len(digits) <= 20 else digits[:20] + "..."


def _check_number(doc: Document, where: Path_, value: Any, key: Key, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        expected = "a whole number" if integer else "a number"
        doc.fail(where, f"{format_path(where)} = {value!r} is not {expected}" + (f" ({key.help})" if key.help else ""))
    number = _as_float(value)
    outside = f"{format_path(where)} = {_number_text(value)} is outside {_range_text(key)}" \
              + (f" ({key.help})" if key.help else "")
    if number is None:
        doc.fail(where, outside)
    if integer and not number.is_integer():
        doc.fail(where, f"{format_path(where)} = {value!r} is not a whole number")
    if not math.isfinite(number):
        doc.fail(where, f"{format_path(where)} = {value!r} is not a finite number")
    low_bad = key.lo is not None and (value <= key.lo if key.lo_open else value < key.lo)
    high_bad = key.hi is not None and value > key.hi
    if low_bad or high_bad:
        doc.fail(where, outside)
    return int(value) if integer else number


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
