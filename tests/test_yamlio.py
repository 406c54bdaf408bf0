"""YAML with line numbers and the strict schema of fesrun.io.yamlio.

Every user-facing file goes through these two functions, so every mistake must come out as
``file:line: message`` naming the offending value and what was expected.
"""

from __future__ import annotations

import math
import os
import re
import textwrap

import pytest

from fesrun.errors import (
    InputError,
    InputFileError,
    ProtocolFileError,
    RigConfigError,
    SubjectFileError,
)
from fesrun.io import textfiles, yamlio
from fesrun.io.yamlio import (
    MAX_ALIASES,
    MAX_DEPTH,
    MAX_INT,
    MAX_VALUES,
    MAX_YAML_BYTES,
    Document,
    check_mapping,
    check_value,
    format_path,
    load_document,
    parse_scalar,
)
from fesrun.settings import Key

PATH = "some/file.yaml"


def doc(text: str, error_type: type = InputFileError) -> Document:
    return load_document(PATH, error_type, textwrap.dedent(text))


def raises_at(line: int | None, match: str, error_type: type = InputFileError):
    """Context manager: an ``error_type`` at ``line`` whose message matches ``match``."""
    return _RaisesAt(line, match, error_type)


class _RaisesAt:
    def __init__(self, line, match, error_type):
        self.line, self.match, self.error_type = line, match, error_type

    def __enter__(self):
        self._cm = pytest.raises(self.error_type, match=self.match)
        self.info = self._cm.__enter__()
        return self.info

    def __exit__(self, *exc):
        suppressed = self._cm.__exit__(*exc)
        if suppressed:
            err = self.info.value
            assert err.line == self.line, f"reported line {err.line}, expected {self.line}: {err}"
            assert err.path == PATH
            where = PATH if self.line is None else f"{PATH}:{self.line}"
            assert str(err) == f"{where}: {err.detail}"
        return suppressed


# -- line numbers -------------------------------------------------------------------------------

NESTED = """\
# a comment line
name: demo            # line 2
stimulation:          # line 3
  channel: 1          # line 4
  max_mA: 80          # line 5
steps:                # line 6
  - rest:             # line 7
      duration_s: 60  # line 8

  - push_pull:        # line 10
      knee_deg: [0, 5,
                 10, 20]
  - pendulum: {drops: 3,
               record_s: 10}
"""


@pytest.mark.parametrize("where, line", [
    ((), 2),                                   # the top mapping starts at its first key
    (("name",), 2),
    (("stimulation",), 3),
    (("stimulation", "channel"), 4),
    (("stimulation", "max_mA"), 5),
    (("steps",), 6),
    (("steps", 0), 7),
    (("steps", 0, "rest"), 7),
    (("steps", 0, "rest", "duration_s"), 8),
    (("steps", 1), 10),
    (("steps", 1, "push_pull", "knee_deg"), 11),
    (("steps", 1, "push_pull", "knee_deg", 0), 11),
    (("steps", 1, "push_pull", "knee_deg", 1), 11),
    (("steps", 1, "push_pull", "knee_deg", 2), 12),
    (("steps", 1, "push_pull", "knee_deg", 3), 12),
    (("steps", 2, "pendulum", "drops"), 13),
    (("steps", 2, "pendulum", "record_s"), 14),
])
def test_line_of_keys_and_items(where, line):
    d = doc(NESTED)
    assert d.line(where) == line


def test_line_of_missing_location_is_its_closest_parent():
    d = doc(NESTED)
    assert d.line(("steps", 0, "rest", "knee_deg")) == 7          # absent key: its mapping's line
    assert d.line(("stimulation", "frequency_Hz")) == 3
    assert d.line(("steps", 1, "push_pull", "knee_deg", 9)) == 11  # past the end of the list
    assert d.line(("nowhere", "at", "all")) == 2                   # the top level


def test_values_are_plain_python():
    d = doc(NESTED)
    assert d.data["stimulation"] == {"channel": 1, "max_mA": 80}
    assert d.data["steps"][1] == {"push_pull": {"knee_deg": [0, 5, 10, 20]}}
    assert d.data["steps"][2] == {"pendulum": {"drops": 3, "record_s": 10}}


def test_fail_raises_the_document_error_type_at_the_line():
    d = doc(NESTED, ProtocolFileError)
    with raises_at(13, r"^some/file\.yaml:13: drops is bad$", ProtocolFileError):
        d.fail(("steps", 2, "pendulum", "drops"), "drops is bad")


def test_reads_a_real_file(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("a: 1\nb:\n  - x\n  - y\n", encoding="utf-8")
    d = load_document(path)
    assert d.path == str(path)
    assert d.data == {"a": 1, "b": ["x", "y"]}
    assert d.line(("b", 1)) == 4


def test_missing_file(tmp_path):
    path = tmp_path / "absent.yaml"
    with pytest.raises(SubjectFileError, match="file not found") as info:
        load_document(path, SubjectFileError)
    assert info.value.line is None
    assert str(info.value) == f"{path}: file not found"


def test_undecodable_file(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes("name: caf\xe9\n".encode("latin-1"))
    with pytest.raises(InputFileError, match="can't read the file"):
        load_document(path)


def test_format_path():
    assert format_path(()) == "(top level)"
    assert format_path(("steps", 2, "current_mA")) == "steps[2].current_mA"
    assert format_path(("knee", "alpha")) == "knee.alpha"
    assert format_path(("a", 0, 1)) == "a[0][1]"


# -- syntax errors ------------------------------------------------------------------------------

@pytest.mark.parametrize("text, line, match", [
    pytest.param("a: 1\nb: 2\n  c: 3\nd: 4\n", 3, "mapping values are not allowed here", id="indented-key"),
    pytest.param("a: 1\nb: x: y\n", 2, "mapping values are not allowed here", id="two-colons"),
    pytest.param("a: 1\n\tb: 2\n", 2, r"found character '\\t' that cannot start any token", id="tab"),
    pytest.param("a:\n  - 1\n  - 2\n b: 3\n", 4, "expected <block end>", id="bad-dedent"),
    pytest.param("a: [1, 2\nb: 3\n", 2, "expected ',' or ']'", id="unclosed-list"),
    pytest.param("a: 1\nb: 'unterminated\n", 3, "found unexpected end of stream", id="unclosed-quote"),
    pytest.param("a: 1\nb: *nothing\n", 2, "found undefined alias 'nothing'", id="undefined-alias"),
    pytest.param("a: 1\nb: !!python/object:os.system x\n", 2, "bad value: could not determine a constructor",
                 id="unsafe-tag"),
])
def test_syntax_error_line(text, line, match):
    with raises_at(line, match) as info:
        load_document(PATH, InputFileError, text)
    assert "YAML syntax error" in str(info.value) or "bad value" in str(info.value)


def test_syntax_error_keeps_the_error_type():
    with pytest.raises(RigConfigError):
        load_document(PATH, RigConfigError, "a: 1\n  b: 2\n")


# -- scalars ------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, value", [
    ("1e-10", 1e-10),           # YAML 1.1 would read these as text
    ("3.0e5", 3.0e5),
    ("2.81e-14", 2.81e-14),
    ("-2E3", -2000.0),
    ("+1e3", 1000.0),
    (".5e-3", 5e-4),
    ("1.0e+5", 1.0e5),          # valid YAML 1.1 float anyway
    ("-94.2", -94.2),
])
def test_unquoted_exponents_are_numbers(text, value):
    got = doc(f"x: {text}\n").data["x"]
    assert isinstance(got, float)
    assert got == pytest.approx(value, rel=1e-15)


@pytest.mark.parametrize("text, value", [
    ("'1e-10'", "1e-10"),
    ('"3.0e5"', "3.0e5"),
    ("'42'", "42"),
    ("1e", "1e"),               # not a number
    ("e5", "e5"),
    ("1e5x", "1e5x"),
    ("abc", "abc"),
])
def test_quoted_or_non_numbers_stay_text(text, value):
    got = doc(f"x: {text}\n").data["x"]
    assert isinstance(got, str)
    assert got == value


def test_other_scalars():
    d = doc("i: 3\nf: 2.5\nb: true\nn: null\ne:\ns: text\nl: [1e-3, '1e-3']\n").data
    assert d["i"] == 3 and type(d["i"]) is int
    assert d["f"] == 2.5
    assert d["b"] is True
    assert d["n"] is None and d["e"] is None
    assert d["s"] == "text"
    assert d["l"] == [1e-3, "1e-3"]


def test_non_finite_floats_are_read_then_rejected_by_the_schema():
    d = doc("a: .nan\nb: .inf\nc: -.inf\n")
    assert math.isnan(d.data["a"]) and d.data["b"] == math.inf and d.data["c"] == -math.inf
    keys = [Key("a", "number"), Key("b", "number"), Key("c", "number")]
    with raises_at(1, r"a = nan is not a finite number"):
        check_mapping(d, (), d.data, keys)
    with raises_at(2, r"b = inf is not a finite number"):
        check_mapping(d, (), {"b": d.data["b"]}, keys[1:2])
    with raises_at(3, r"c = -inf is not a finite number"):
        check_mapping(d, (), {"c": d.data["c"]}, keys[2:])


# -- duplicate keys, empty files, the top level ---------------------------------------------------

def test_duplicate_top_level_key():
    with raises_at(3, r"^some/file\.yaml:3: name is given twice$"):
        doc("name: a\nsteps: []\nname: b\n")


def test_duplicate_nested_key():
    text = """\
    knee:
      alpha: 1.29
      beta: 40.3
      alpha: 1.3
    """
    with raises_at(4, r"knee\.alpha is given twice"):
        doc(text)


def test_duplicate_key_in_a_list_item():
    with raises_at(3, r"steps\[1\]\.rest\.duration_s is given twice"):
        doc("steps:\n  - rest: {duration_s: 1}\n  - rest: {duration_s: 1, duration_s: 2}\n")


def test_same_key_in_different_mappings_is_fine():
    d = doc("a: {x: 1}\nb: {x: 2}\n")
    assert d.data == {"a": {"x": 1}, "b": {"x": 2}}


@pytest.mark.parametrize("text", ["", "\n\n", "   \n", "# only a comment\n"])
def test_empty_file(text):
    with raises_at(1, "the file is empty"):
        load_document(PATH, InputFileError, text)


@pytest.mark.parametrize("text, line", [
    ("- a\n- b\n", 1),
    ("# header\n\n- a\n", 3),
    ("just text\n", 1),
    ("42\n", 1),
])
def test_top_level_must_be_a_mapping(text, line):
    with raises_at(line, "the file must be a mapping of names to values"):
        load_document(PATH, InputFileError, text)


def test_complex_keys_are_refused():
    with raises_at(2, "mapping keys must be plain names"):
        doc("a: 1\n[x, y]: 2\n")


# -- check_mapping ------------------------------------------------------------------------------

KEYS = [
    Key("name", "str", required=True, help="protocol name"),
    Key("rate_Hz", "number", default=100.0, lo=10.0, hi=1000.0, help="control-loop rate, Hz"),
    Key("train_s", "number", default=2.0, lo=0.0, lo_open=True, hi=3600.0, help="length of each train, s"),
    Key("offset", "number", default=0.0),
    Key("count", "int", default=20, lo=3, hi=200, help="number of trains"),
    Key("enabled", "bool", default=True),
    Key("mode", "str", default="sim", choices=("sim", "rig")),
    Key("angles", "numbers", default=[0.0], lo=-5.0, hi=120.0, min_items=2),
    Key("current_mA", "number_or_name", default="saturation", lo=0.0, hi=130.0, choices=("saturation", "threshold")),
    Key("extra", "mapping", default=None),
    Key("items", "list", default=None),
]


def check(body: str, keys=KEYS, **kwargs) -> dict:
    d = doc("name: test\n" + textwrap.dedent(body))
    return check_mapping(d, (), d.data, keys, **kwargs)


def test_defaults_are_filled_in():
    out = check("")
    assert out == {"name": "test", "rate_Hz": 100.0, "train_s": 2.0, "offset": 0.0, "count": 20, "enabled": True,
                   "mode": "sim", "angles": [0.0], "current_mA": "saturation", "extra": None, "items": None}


def test_valid_values_are_converted():
    out = check("rate_Hz: 200\ncount: 5\nangles: [1, 2.5]\ncurrent_mA: 40\noffset: -3\nextra: {a: 1}\n"
                "items: [1, x]\nmode: rig\nenabled: false\n")
    assert out["rate_Hz"] == 200.0 and type(out["rate_Hz"]) is float
    assert out["count"] == 5 and type(out["count"]) is int
    assert out["angles"] == [1.0, 2.5]
    assert out["current_mA"] == 40.0
    assert out["offset"] == -3.0
    assert out["extra"] == {"a": 1} and out["items"] == [1, "x"]
    assert out["mode"] == "rig" and out["enabled"] is False


def test_unknown_key_lists_the_known_ones():
    with raises_at(3, r"^some/file\.yaml:3: unknown key trian_s; expected one of: name, rate_Hz, train_s, offset, "
                      r"count, enabled, mode, angles, current_mA, extra, items$"):
        check("count: 4\ntrian_s: 2\n")


def test_unknown_nested_key_names_its_path():
    d = doc("stim:\n  channel: 1\n  max_ma: 80\n")
    with raises_at(3, r"unknown key stim\.max_ma; expected one of: channel, max_mA"):
        check_mapping(d, ("stim",), d.data["stim"], [Key("channel", "int"), Key("max_mA", "number")])


def test_extra_allows_keys():
    d = doc("a: 1\nx_1: 2\n")
    out = check_mapping(d, (), d.data, [Key("a", "int")], extra=lambda name: name.startswith("x_"))
    assert out == {"a": 1}
    with raises_at(2, "unknown key x_1"):
        check_mapping(d, (), d.data, [Key("a", "int")], extra=lambda name: False)


def test_missing_required_key():
    d = doc("# header\nrate_Hz: 100\n")
    with raises_at(2, r"^some/file\.yaml:2: name is missing \(protocol name\)$"):
        check_mapping(d, (), d.data, KEYS)


def test_missing_nested_required_key_is_reported_at_its_mapping():
    d = doc("x: 1\nknee:\n  alpha: 1.0\n")
    with raises_at(2, r"knee\.beta is missing \(1/s\^2\)"):
        check_mapping(d, ("knee",), d.data["knee"], [Key("alpha", "number", required=True),
                                                     Key("beta", "number", required=True, help="1/s^2")])


def test_not_a_mapping():
    d = doc("x: 1\nknee: [1, 2]\n")
    with raises_at(2, r"knee must be a mapping of names to values, got \[1, 2\]"):
        check_mapping(d, ("knee",), d.data["knee"], [Key("alpha", "number")])


@pytest.mark.parametrize("body, line, match", [
    # a string where a number goes
    ("rate_Hz: fast\n", 2, r"^some/file\.yaml:2: rate_Hz = 'fast' is not a number \(control-loop rate, Hz\)$"),
    ("train_s: '2'\n", 2, r"train_s = '2' is not a number"),
    ("train_s: 2 s\n", 2, r"train_s = '2 s' is not a number"),
    # a bool where a number goes (bool is an int in Python)
    ("rate_Hz: true\n", 2, r"rate_Hz = True is not a number"),
    ("count: false\n", 2, r"count = False is not a whole number"),
    ("offset: yes\n", 2, r"offset = True is not a number"),
    # a list or a mapping where a number goes
    ("train_s: [1, 2]\n", 2, r"train_s = \[1, 2\] is not a number"),
    ("offset: {a: 1}\n", 2, r"offset = \{'a': 1\} is not a number"),
    ("offset:\n", 2, r"offset = None is not a number"),
    # a float where an int goes
    ("count: 2.5\n", 2, r"count = 2\.5 is not a whole number"),
    ("count: 1e-1\n", 2, r"count = 0\.1 is not a whole number"),
    ("count: '4'\n", 2, r"count = '4' is not a whole number"),
    # text and bools
    ("mode: hardware\n", 2, r"mode = 'hardware' is not one of sim, rig"),
    ("enabled: 1\n", 2, r"enabled = 1 is not true or false"),
    ("enabled: 'true'\n", 2, r"enabled = 'true' is not true or false"),
    # lists of numbers
    ("angles: [0, ten]\n", 2, r"angles\[1\] = 'ten' is not a number"),
    ("angles:\n  - 0\n  - 10\n  - true\n", 5, r"angles\[2\] = True is not a number"),
    ("angles: {a: 1}\n", 2, r"angles = \{'a': 1\} is not a list of numbers"),
    ("angles: [10]\n", 2, r"angles needs at least 2 value\(s\), got 1"),
    ("angles: 10\n", 2, r"angles needs at least 2 value\(s\), got 1"),
    # a number or a name
    ("current_mA: maximum\n", 2, r"current_mA = 'maximum' is neither a number nor one of saturation, threshold"),
    ("current_mA: [1, 2]\n", 2, r"current_mA = \[1, 2\] is not a number"),
    # mappings and lists
    ("extra: 3\n", 2, r"extra must be a mapping of names to values"),
    ("items: {}\n", 2, r"items must be a list of at least 1 item\(s\)"),
    ("items: []\n", 2, r"items must be a list of at least 1 item\(s\)"),
])
def test_wrong_type(body, line, match):
    with raises_at(line, match):
        check(body)


@pytest.mark.parametrize("body, line, match", [
    ("rate_Hz: 5\n", 2, r"^some/file\.yaml:2: rate_Hz = 5 is outside \[10, 1000\] \(control-loop rate, Hz\)$"),
    ("rate_Hz: 1000.5\n", 2, r"rate_Hz = 1000\.5 is outside \[10, 1000\]"),
    ("train_s: 0\n", 2, r"train_s = 0 is outside \(0, 3600\] \(length of each train, s\)"),
    ("train_s: -1\n", 2, r"train_s = -1 is outside \(0, 3600\]"),
    ("train_s: 1e4\n", 2, r"train_s = 10000 is outside \(0, 3600\]"),
    ("count: 2\n", 2, r"count = 2 is outside \[3, 200\] \(number of trains\)"),
    ("count: 201\n", 2, r"count = 201 is outside \[3, 200\]"),
    ("angles: [0, 130]\n", 2, r"angles\[1\] = 130 is outside \[-5, 120\]"),
    ("angles: [-10, 30]\n", 2, r"angles\[0\] = -10 is outside \[-5, 120\]"),
    ("current_mA: 131\n", 2, r"current_mA = 131 is outside \[0, 130\]"),
    ("current_mA: -1\n", 2, r"current_mA = -1 is outside \[0, 130\]"),
])
def test_out_of_range_names_the_bounds(body, line, match):
    with raises_at(line, match):
        check(body)


@pytest.mark.parametrize("body, value", [
    ("rate_Hz: 10\n", 10.0),         # inclusive bounds
    ("rate_Hz: 1000\n", 1000.0),
    ("rate_Hz: 1e3\n", 1000.0),
])
def test_bounds_are_inclusive(body, value):
    assert check(body)["rate_Hz"] == value


def test_open_lower_bound_admits_anything_above():
    assert check("train_s: 1e-9\n")["train_s"] == 1e-9


def test_unbounded_number_takes_any_finite_value():
    assert check("offset: -1e300\n")["offset"] == -1e300


def test_a_number_where_text_goes():
    d = doc("name: 3\nmode: 1.5\n")
    with raises_at(1, r"name = 3 is not text"):
        check_mapping(d, (), d.data, KEYS)
    with raises_at(2, r"mode = 1\.5 is not text"):
        check_mapping(d, (), {"name": "x", "mode": 1.5}, KEYS)


def test_whole_float_is_accepted_as_int():
    out = check("count: 4.0\n")
    assert out["count"] == 4 and type(out["count"]) is int


@pytest.mark.parametrize("body, line, match", [
    ("rate_Hz: .nan\n", 2, r"rate_Hz = nan is not a finite number"),
    ("offset: .inf\n", 2, r"offset = inf is not a finite number"),
    ("offset: -.inf\n", 2, r"offset = -inf is not a finite number"),
    ("count: .inf\n", 2, r"count = inf is not a whole number"),
    ("count: .nan\n", 2, r"count = nan is not a whole number"),
    ("angles: [1, .nan]\n", 2, r"angles\[1\] = nan is not a finite number"),
    ("current_mA: .nan\n", 2, r"current_mA = nan is not a finite number"),
])
def test_nan_and_inf_are_rejected(body, line, match):
    with raises_at(line, match):
        check(body)


def test_first_problem_in_file_order_of_the_keys():
    # unknown keys are reported before bad values, so a misspelt key is never hidden
    with raises_at(3, "unknown key trian_s"):
        check("count: 2\ntrian_s: 2\n")


def test_check_value_directly():
    d = doc("a: 1\n")
    assert check_value(d, ("a",), 3, Key("a", "number")) == 3.0
    with raises_at(1, r"a = 'x' is not a number \(mm\)"):
        check_value(d, ("a",), "x", Key("a", "number", help="mm"))


def test_schema_bug_is_not_an_input_error():
    d = doc("a: 1\n")
    with pytest.raises(ValueError, match="unknown schema kind") as info:
        check_mapping(d, (), d.data, [Key("a", "complex")])
    assert not isinstance(info.value, InputFileError)


@pytest.mark.parametrize("error_type", [InputFileError, ProtocolFileError, SubjectFileError, RigConfigError])
def test_errors_keep_the_documents_type(error_type):
    d = doc("a: x\n", error_type)
    with pytest.raises(error_type, match=r"a = 'x' is not a number"):
        check_mapping(d, (), d.data, [Key("a", "number")])


# -- untrusted files: no hang, no unbounded memory, no traceback -----------------------------------

def finishes(call, timeout_s: float = 10.0):
    """Run ``call()`` in a daemon thread; fail (rather than hang the suite) if it blocks.

    Only for calls that block in the system (open, read): a thread stuck there releases the GIL.
    Returns the exception ``call`` raised, or None.
    """
    import threading
    outcome = {}

    def run():
        try:
            call()
            outcome["error"] = None
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            outcome["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout_s)
    assert not thread.is_alive(), f"still running after {timeout_s} s: it blocks"
    return outcome["error"]


BILLION_LAUGHS = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"{name}: &{name} [{', '.join(['*' + prev] * 9)}]\n" for prev, name in zip("abcdefgh", "bcdefghi"))


def test_billion_laughs_is_refused():
    with raises_at(4, rf"too many aliases: more than {MAX_ALIASES} uses of anchors"):  # at d: [*c, ...]
        doc(BILLION_LAUGHS)


def test_an_alias_expanding_to_too_many_values_is_refused(monkeypatch):
    monkeypatch.setattr(yamlio, "MAX_VALUES", 1000)
    text = "big: &big [" + ", ".join(["1"] * 100) + "]\nuses: [" + ", ".join(["*big"] * 20) + "]\n"
    with raises_at(2, r"the document expands to more than 1000 values \(aliases copy their anchor's value\)"):
        doc(text)
    assert len(doc("big: &big [" + ", ".join(["1"] * 100) + "]\nuses: [*big, *big, *big]\n").data["uses"]) == 3


def test_too_many_values_are_refused_while_composing(monkeypatch):
    monkeypatch.setattr(yamlio, "MAX_VALUES", 1000)
    text = "a: 1\nmany:\n" + "".join(f"  - {i}\n" for i in range(2000))
    with raises_at(1000, r"the document expands to more than 1000 values"):   # the 1001st value: top, 1, many, 0...
        doc(text)


def test_the_real_limits():
    assert (MAX_YAML_BYTES, MAX_DEPTH, MAX_ALIASES, MAX_VALUES, MAX_INT) == (2**20, 64, 200, 100_000, 2**63)


@pytest.mark.parametrize("text, line", [
    ("a: &x [*x]\n", 1),
    ("a: 1\nb: &x\n  c: 1\n  d: *x\n", 4),
    ("a: &x\n  - 1\n  - [2, *x]\n", 3),
])
def test_recursive_alias(text, line):
    with raises_at(line, r"^some/file\.yaml:\d+: recursive alias \(an anchor used inside itself\)$"):
        doc(text)


@pytest.mark.parametrize("depth", [500, 10_000])
def test_deeply_nested_flow_lists(depth):
    with raises_at(1, rf"^some/file\.yaml:1: nested deeper than {MAX_DEPTH} levels$"):
        doc("a: " + "[" * depth + "]" * depth + "\n")


def test_unclosed_deep_nesting_is_refused_not_a_traceback():
    with raises_at(1, "nested deeper than"):
        doc("a: " + "[" * 10_000 + "\n")


def test_nesting_limit_is_exact_and_names_the_line():
    def nested(levels: int) -> str:   # the top mapping, then levels - 1 mappings inside one another
        return "".join("  " * i + f"k{i}:\n" for i in range(levels - 1)) + "  " * (levels - 1) + "v: 1\n"
    assert doc(nested(MAX_DEPTH)).data["k0"]["k1"]["k2"] is not None
    with raises_at(MAX_DEPTH + 1, rf"nested deeper than {MAX_DEPTH} levels"):   # the 65th starts on line 65
        doc(nested(MAX_DEPTH + 1))


def test_nesting_by_alias_expansion_is_limited_too():
    half = MAX_DEPTH // 2 + 1
    text = f"a: &a {'[' * half}1{']' * half}\nb: {'[' * half}*a{']' * half}\n"
    with raises_at(2, "nested deeper than 64 levels"):     # at the alias whose copy goes too deep
        doc(text)


def test_a_recursion_error_in_the_composer_is_reported(monkeypatch):
    monkeypatch.setattr(yamlio, "MAX_DEPTH", 10**9)       # the safety net under the depth limit
    with raises_at(1, "nested deeper than"):
        doc("a: " + "[" * 10_000 + "]" * 10_000 + "\n")


@pytest.mark.parametrize("digits, shown", [
    ("7" * 400, "7" * 20 + "..."),
    ("7" * 5000, "7" * 20 + "..."),                      # more digits than Python's int() converts
    ("-" + "7" * 30, "-" + "7" * 19 + "..."),
    ("9223372036854775809", "9223372036854775809"),      # 2**63 + 1
    ("0x" + "f" * 17, "0x" + "f" * 17),
    ("1:" * 100_000 + "1", "1:" * 10 + "..."),             # base 60: quadratic to compute, refused unread
])
def test_integers_out_of_range(digits, shown):
    with raises_at(2, rf"^some/file\.yaml:2: integer {re.escape(shown)} is out of range "
                      rf"\(whole numbers must be within \+-2\*\*63\)$"):
        doc(f"a: 1\nb: {digits}\n")


@pytest.mark.parametrize("text, message", [
    ("040", "040 would be read as an octal number; write it without the leading 0"),
    ("-012", "-012 would be read as an octal number"),
    ("1:30", "1:30 would be read as a base-60 number; write the number you mean"),
    ("1:30.5", "1:30.5 would be read as a base-60 number"),
    ("1e-400", "1e-400 is too small a number: it would be read as 0"),
])
def test_yaml_1_1_numbers_that_would_be_misread_are_refused(text, message):
    """A current limit of 040 mA read as 32, a gain of 1:30 read as 90: refused in files and on the command line."""
    with raises_at(2, rf"^some/file\.yaml:2: {re.escape(message)}"):
        doc(f"a: 1\nb: {text}\n")
    with pytest.raises(ValueError, match=re.escape(message)):
        yamlio.parse_scalar(text)
    assert doc(f"a: '{text}'\n").data == {"a": text}          # quoted, it is text as written


def test_integers_at_the_limit_are_read():
    d = doc(f"a: {2**63}\nb: {-2**63}\nc: 0b{'1' * 63}\n").data
    assert d == {"a": 2**63, "b": -2**63, "c": 2**63 - 1}


@pytest.mark.parametrize("key, match", [
    (Key("a", "number", hi=10.0), r"a = 10000000000000000000\.\.\. is outside \[-inf, 10\]"),
    (Key("a", "int"), r"a = 10000000000000000000\.\.\. is outside \[-inf, inf\]"),
    (Key("a", "number"), r"a = 10000000000000000000\.\.\. is outside"),
])
def test_check_number_of_an_int_too_large_for_a_float(key, match):
    d = doc("a: 1\n")
    with raises_at(1, match):
        check_value(d, ("a",), 10**400, key)
    with raises_at(1, r"a = \(an integer of about 5001 digits\) is outside"):
        check_value(d, ("a",), 10**5000, key)


def test_a_long_run_of_digits_is_text_quickly():
    # the old number pattern backtracked quadratically: 20 000 digits took seconds, 1 MiB hours
    text = "1" * 20_000 + "x"
    assert doc(f"a: {text}\n").data["a"] == text


def test_legitimate_anchors_and_aliases():
    text = """\
    defaults: &rest {duration_s: 60}
    knee: &knee [0, 10, 20]
    steps:
      - rest: *rest
      - push_pull: {knee_deg: *knee}
      - rest: *rest
    """
    d = doc(text)
    assert d.data["steps"] == [{"rest": {"duration_s": 60}}, {"push_pull": {"knee_deg": [0, 10, 20]}},
                               {"rest": {"duration_s": 60}}]
    assert d.data["steps"][0]["rest"] is not d.data["steps"][2]["rest"]       # copies, not shared
    assert d.line(("steps", 2, "rest")) == 6                                  # the alias's line
    assert d.line(("steps", 1, "push_pull", "knee_deg")) == 5
    assert d.line(("steps", 2, "rest", "duration_s")) == 1                    # inside: the anchor's lines


def test_many_aliases_up_to_the_limit():
    text = "d: &d 1\nl: [" + ", ".join(["*d"] * MAX_ALIASES) + "]\n"
    assert doc(text).data["l"] == [1] * MAX_ALIASES
    with raises_at(2, "too many aliases"):
        doc("d: &d 1\nl: [" + ", ".join(["*d"] * (MAX_ALIASES + 1)) + "]\n")


# -- what a file name points to -------------------------------------------------------------------

def test_dev_zero_is_refused():
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    with pytest.raises(InputFileError) as info:
        load_document("/dev/zero")
    assert str(info.value) == ("/dev/zero: can't read the file: not a regular file (a character device); "
                               "give a YAML file")


def make_fifo(tmp_path):
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    path = tmp_path / "pipe.yaml"
    os.mkfifo(path)
    return path


def test_a_fifo_is_refused_at_once(tmp_path):
    path = make_fifo(tmp_path)
    error = finishes(lambda: load_document(path, ProtocolFileError))
    assert isinstance(error, ProtocolFileError)
    assert str(error) == f"{path}: can't read the file: not a regular file (a FIFO); give a YAML file"


def test_a_fifo_swapped_in_after_the_check_is_refused_too(tmp_path, monkeypatch):
    path, regular = make_fifo(tmp_path), tmp_path / "regular.yaml"
    regular.write_text("a: 1\n", encoding="utf-8")
    real_stat = os.stat
    monkeypatch.setattr(textfiles.os, "stat", lambda p, *a, **k: real_stat(regular if str(p) == str(path) else p,
                                                                          *a, **k))
    error = finishes(lambda: load_document(path))
    assert isinstance(error, InputFileError) and "not a regular file (a FIFO)" in str(error)


def test_a_directory_is_refused(tmp_path):
    with pytest.raises(SubjectFileError) as info:
        load_document(tmp_path, SubjectFileError)
    assert str(info.value) == f"{tmp_path}: can't read the file: not a regular file (a directory); give a YAML file"


def test_a_file_over_the_limit_is_refused(tmp_path):
    path = tmp_path / "huge.yaml"
    path.write_bytes(b"a: 1\n" + b"#" * MAX_YAML_BYTES)
    with pytest.raises(InputFileError) as info:
        load_document(path)
    assert str(info.value) == f"{path}: the file is larger than 1 MiB (the limit for a YAML file)"


def test_the_size_limit_is_exact(tmp_path, monkeypatch):
    monkeypatch.setattr(yamlio, "MAX_YAML_BYTES", 10)
    path = tmp_path / "small.yaml"
    path.write_bytes(b"a: 1234567")                       # 10 bytes
    assert load_document(path).data == {"a": 1234567}
    path.write_bytes(b"a: 12345678")                      # 11 bytes
    with pytest.raises(InputFileError, match=r"the file is larger than 10 bytes \(the limit for a YAML file\)$"):
        load_document(path)


def test_undecodable_file_names_the_line(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes("a: 1\nname: caf\xe9\n".encode("latin-1"))
    with pytest.raises(InputFileError) as info:
        load_document(path)
    assert info.value.line == 2
    assert str(info.value) == f"{path}:2: can't read the file: not UTF-8 text (byte 0xe9); save it as UTF-8"


def test_a_name_with_a_nul_byte_is_refused():
    with pytest.raises(InputFileError, match="can't read the file"):
        load_document("bad\0name.yaml")


# -- parse_scalar: a command-line value read as in a file ---------------------------------------------

@pytest.mark.parametrize("text, value", [
    ("3", 3), ("-3", -3), ("0x10", 16), ("2.5", 2.5), ("1e300", 1e300), ("1e-10", 1e-10), ("3.0e5", 3.0e5),
    ("true", True), ("false", False), ("yes", True), ("null", None), ("~", None),
    ("abc", "abc"), ("'3'", "3"), ('"1e-10"', "1e-10"), (" 4 ", 4), ("5 # a comment", 5),
    ("[1, 2]", "[1, 2]"), ("a: b", "a: b"), ("*nothing", "*nothing"), ("'unclosed", "'unclosed"),
    ("[" * 10_000, "[" * 10_000), (str(2**63), 2**63),
])
def test_parse_scalar(text, value):
    got = parse_scalar(text)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize("text", ["7" * 400, "7" * 5000, str(2**63 + 1)])
def test_parse_scalar_refuses_an_integer_out_of_range(text):
    with pytest.raises(ValueError, match=r"^integer \d{19,20}(\.\.\.)? is out of range"):
        parse_scalar(text)


@pytest.mark.parametrize("text", ["1e300", "1e-10", "3", "true", "'3'", "2.5", "0x1f", "1_000", ".inf", "text"])
def test_parse_scalar_agrees_with_a_file(text):
    from_file = doc(f"v: {text}\n").data["v"]
    got = parse_scalar(text)
    assert got == from_file and type(got) is type(from_file)


# -- the CSV table of `report stats --table` -------------------------------------------------------

def test_read_table_refuses_a_fifo_and_dev_zero(tmp_path):
    from fesrun.analysis.report import read_table
    path = make_fifo(tmp_path)
    error = finishes(lambda: read_table(path))
    assert isinstance(error, InputError)
    assert str(error) == f"{path}: can't read the file: not a regular file (a FIFO); give a CSV table"
    if os.path.exists("/dev/zero"):
        with pytest.raises(InputError, match=r"^/dev/zero: can't read the file: not a regular file "
                                             r"\(a character device\); give a CSV table$"):
            read_table("/dev/zero")


def test_read_table_refuses_a_missing_or_huge_table(tmp_path, monkeypatch):
    from fesrun.analysis import report
    with pytest.raises(InputError, match=r"absent\.csv: file not found$"):
        report.read_table(tmp_path / "absent.csv")
    monkeypatch.setattr(report, "MAX_TABLE_BYTES", 100)
    path = tmp_path / "big.csv"
    path.write_text("subject,condition,x\n" + "1,A,1.0\n" * 20, encoding="utf-8")
    with pytest.raises(InputError, match=r"the file is larger than 100 bytes \(the limit for a CSV table\)$"):
        report.read_table(path)


def test_read_table_reports_a_field_too_large_for_csv(tmp_path):
    from fesrun.analysis.report import read_table
    path = tmp_path / "wide.csv"
    path.write_text("subject,condition,x\n1,A,1.0\n1,B,\"" + "9" * 200_000 + "\"\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"wide\.csv:3: not a CSV table: field larger than field limit"):
        read_table(path)
