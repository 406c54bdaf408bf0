"""Protocol files: every kind of bad input is reported as file:line with the offending field and
value; the built-in protocols hold the source's numbers; compiled plans match the settings by hand.
"""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from fesrun.errors import InputError, ProtocolFileError
from fesrun.protocol.plans import PlanContext, compile_step, summarize
from fesrun.protocol.schema import STEP_KINDS, builtin_protocol, load_protocol

PATH = "protocols/test.yaml"

# Four header lines: the first step of a body is on line 5.
HEADER = """\
name: test
sample_rate_Hz: 100
stimulation: {channel: 1, max_mA: 80}
steps:
"""


def body(steps: str, header: str = HEADER) -> str:
    return header + textwrap.dedent(steps)


def load(text: str, known=None):
    return load_protocol(PATH, known=known, text=text)


# -- one case for each kind of bad input --------------------------------------------------------

BAD = [
    # YAML syntax errors
    pytest.param(body("""\
          - rest: {duration_s: 60}
          - rest: duration_s: 1
        """), 6, r"YAML syntax error: mapping values are not allowed here", id="syntax-two-colons"),
    pytest.param(body("""\
          - rest:
              duration_s: 60
             knee_deg: 3
        """), 7, r"YAML syntax error: expected <block end>", id="syntax-indentation"),
    pytest.param(body("  - rest:\n\t  duration_s: 60\n"), 6, r"YAML syntax error: found character '\\t'", id="syntax-tab"),
    pytest.param(body("""\
          - threshold_ramp:
              train_s: 2
              train_s: 3
        """), 7, r"steps\[0\]\.threshold_ramp\.train_s is given twice", id="duplicate-key"),
    pytest.param("", 1, r"the file is empty", id="empty-file"),
    pytest.param("- rest: {duration_s: 1}\n", 1, r"the file must be a mapping", id="top-level-list"),

    # unknown keys
    pytest.param("name: t\nsampel_rate_Hz: 100\nsteps:\n  - rest: {duration_s: 1}\n", 2,
                 r"unknown key sampel_rate_Hz; expected one of: name, description, sample_rate_Hz, stimulation, "
                 r"steps, controller$", id="unknown-top-level-key"),
    pytest.param(body("  - rest: {duration_s: 1}\n",
                      "name: t\nsample_rate_Hz: 100\nstimulation:\n  max_ma: 80\nsteps:\n"), 4,
                 r"unknown key stimulation\.max_ma; expected one of: channel, frequency_Hz, pulse_width_us, max_mA$",
                 id="unknown-stimulation-key"),
    pytest.param(body("""\
          - threshold_ramp:
              knee_deg: 60
              trian_s: 2
        """), 7, r"unknown key steps\[0\]\.threshold_ramp\.trian_s; expected one of: name, knee_deg, first_mA, "
                 r"last_mA, count, train_s, rest_s, average_last_s, lead_s$", id="unknown-step-key-typo"),
    pytest.param(body("""\
          - rest: {duration_s: 10}
          - pendulum: {drops: 3, record: 10}
        """), 6, r"unknown key steps\[1\]\.pendulum\.record; expected one of: name, release_knee_deg, drops, "
                 r"hold_s, record_s$", id="unknown-step-key-flow"),

    # step structure
    pytest.param(body("""\
          - rest: {duration_s: 1}
          - threshold_rmap: {count: 4}
        """), 6, r"steps\[1\]: unknown step kind 'threshold_rmap'; expected one of: threshold_ramp, push_pull, "
                 r"isometric, pendulum, sinusoid, fatigue, closed_loop, contraction, rest$", id="unknown-step-kind"),
    pytest.param(body("""\
          - rest: {duration_s: 1}
            push_pull: {}
        """), 5, r"steps\[0\] must be one step kind with its settings, e\.g\. '- rest: \{duration_s: 60\}'; "
                 r"kinds: threshold_ramp, push_pull", id="step-with-two-kinds"),
    pytest.param(body("""\
          - rest: {duration_s: 1}
          - rest
        """), 6, r"steps\[1\] must be one step kind with its settings", id="step-is-a-string"),
    pytest.param(body("  - [rest, 60]\n"), 5, r"steps\[0\] must be one step kind", id="step-is-a-list"),
    pytest.param(body("  - {}\n"), 5, r"steps\[0\] must be one step kind", id="step-is-empty"),
    pytest.param(body("  - rest: 60\n"), 5, r"steps\[0\]\.rest must be a mapping of names to values, got 60",
                 id="step-settings-not-a-mapping"),
    pytest.param(body("  - rest:\n"), 5, r"steps\[0\]\.rest\.duration_s is missing \(length of the rest, s\)",
                 id="step-missing-required-key"),
    pytest.param(body("  - rest: {duration_s: 1, name: 'long rest'}\n"), 5,
                 r"steps\[0\]\.rest\.name = 'long rest' may hold only letters, digits, _ and -", id="bad-step-name"),

    # wrong types
    pytest.param(body("""\
          - threshold_ramp:
              train_s: two
        """), 6, r"steps\[0\]\.threshold_ramp\.train_s = 'two' is not a number \(length of each train, s\)$",
                 id="string-for-a-number"),
    pytest.param(body("""\
          - threshold_ramp:
              train_s: 2
              rest_s: [1, 2]
        """), 7, r"steps\[0\]\.threshold_ramp\.rest_s = \[1, 2\] is not a number", id="list-for-a-number"),
    pytest.param(body("  - pendulum: {drops: '3'}\n"), 5, r"steps\[0\]\.pendulum\.drops = '3' is not a whole number",
                 id="quoted-number"),
    pytest.param(body("  - threshold_ramp: {count: yes}\n"), 5,
                 r"steps\[0\]\.threshold_ramp\.count = True is not a whole number", id="bool-for-a-number"),
    pytest.param(body("  - threshold_ramp: {count: 4.5}\n"), 5,
                 r"steps\[0\]\.threshold_ramp\.count = 4\.5 is not a whole number", id="float-for-an-int"),
    pytest.param(body("""\
          - push_pull:
              knee_deg: [0, 10, 20,
                         thirty, 40]
        """), 7, r"steps\[0\]\.push_pull\.knee_deg\[3\] = 'thirty' is not a number", id="string-in-a-list"),
    pytest.param(body("  - isometric: {current_mA: max}\n"), 5,
                 r"steps\[0\]\.isometric\.current_mA = 'max' is neither a number nor one of saturation, threshold",
                 id="unknown-level-name"),
    pytest.param("name: 3\nsteps:\n  - rest: {duration_s: 1}\n", 1, r"name = 3 is not text", id="number-for-text"),
    pytest.param(body("  - rest: {duration_s: 1}\n", "name: t\nsample_rate_Hz: 100 Hz\nsteps:\n"), 2,
                 r"sample_rate_Hz = '100 Hz' is not a number \(control-loop rate, Hz\)", id="number-with-unit"),
    pytest.param("name: t\nsteps:\n  rest: {duration_s: 1}\n", 2, r"steps must be a list of at least 1 item",
                 id="steps-not-a-list"),
    pytest.param("name: t\nstimulation: 80\nsteps:\n  - rest: {duration_s: 1}\n", 2,
                 r"stimulation must be a mapping of names to values", id="stimulation-not-a-mapping"),

    # impossible values
    pytest.param(body("  - rest: {duration_s: -5}\n"), 5,
                 r"steps\[0\]\.rest\.duration_s = -5 is outside \(0, 7200\] \(length of the rest, s\)$",
                 id="negative-duration"),
    pytest.param(body("  - threshold_ramp: {train_s: 0}\n"), 5,
                 r"steps\[0\]\.threshold_ramp\.train_s = 0 is outside \(0, 3600\]", id="zero-duration"),
    pytest.param(body("  - rest: {duration_s: .nan}\n"), 5, r"steps\[0\]\.rest\.duration_s = nan is not a finite number",
                 id="nan-duration"),
    pytest.param(body("""\
          - threshold_ramp:
              first_mA: 20
              last_mA: 140
        """), 7, r"steps\[0\]\.threshold_ramp\.last_mA = 140 is outside \[0, 130\]", id="current-above-130"),
    pytest.param(body("  - threshold_ramp: {first_mA: -2}\n"), 5,
                 r"steps\[0\]\.threshold_ramp\.first_mA = -2 is outside \[0, 130\]", id="negative-current"),
    pytest.param(body("  - rest: {duration_s: 1}\n", "name: t\nstimulation: {channel: 1,\n  max_mA: 150}\nsteps:\n"),
                 3, r"stimulation\.max_mA = 150 is outside \(0, 130\]", id="max_mA-above-130"),
    pytest.param(body("  - rest: {duration_s: 1}\n", "name: t\nstimulation: {channel: 9}\nsteps:\n"), 2,
                 r"stimulation\.channel = 9 is outside \[1, 8\]", id="channel-out-of-range"),
    pytest.param(body("  - rest: {duration_s: 1}\n", "name: t\nsample_rate_Hz: 5\nsteps:\n"), 2,
                 r"sample_rate_Hz = 5 is outside \[10, 1000\]", id="sample-rate-too-low"),
    pytest.param(body("""\
          - threshold_ramp:
              count: 2
        """), 6, r"steps\[0\]\.threshold_ramp\.count = 2 is outside \[3, 200\] \(number of trains, evenly spaced\)",
                 id="count-2"),
    pytest.param(body("""\
          - threshold_ramp:
              first_mA: 50
              last_mA: 40
        """), 7, r"steps\[0\]\.threshold_ramp\.last_mA: last_mA = 40 must be above first_mA = 50$",
                 id="last-below-first"),
    pytest.param(body("  - threshold_ramp: {first_mA: 40, last_mA: 40}\n"), 5,
                 r"last_mA = 40 must be above first_mA = 40", id="last-equals-first"),
    pytest.param(body("""\
          - threshold_ramp:
              train_s: 2
              average_last_s: 3
        """), 7, r"steps\[0\]\.threshold_ramp\.average_last_s: average_last_s = 3 is longer than train_s = 2$",
                 id="average-longer-than-train"),
    pytest.param(body("""\
          - isometric:
              current_mA: 50
              train_s: 0.5
        """), 5, r"steps\[0\]\.isometric\.average_last_s: average_last_s = 1 is longer than train_s = 0\.5",
                 id="default-average-longer-than-train"),
    pytest.param(body("""\
          - threshold_ramp:
              train_s: 2.005
        """), 6, r"steps\[0\]\.threshold_ramp\.train_s = 2\.005 s is not a whole number of samples at 100 Hz$",
                 id="duration-not-whole-samples"),
    pytest.param(body("  - push_pull: {hold_s: 0.25}\n", "name: t\nsample_rate_Hz: 30\nsteps:\n"), 4,
                 r"steps\[0\]\.push_pull\.hold_s = 0\.25 s is not a whole number of samples at 30 Hz",
                 id="duration-not-whole-samples-at-30Hz"),
    pytest.param(body("""\
          - fatigue:
              current_mA: 50
              recovery_train_s: 10
              recovery_every_s: 10
        """), 7, r"steps\[0\]\.fatigue\.recovery_train_s: recovery_train_s = 10 must be shorter than "
                 r"recovery_every_s = 10$", id="recovery-train-not-shorter"),
    pytest.param(body("  - fatigue: {current_mA: 50, recovery_every_s: 0.5}\n"), 5,
                 r"recovery_train_s = 1 must be shorter than recovery_every_s = 0\.5", id="recovery-every-too-short"),
    pytest.param(body("""\
          - sinusoid:
              current_mA: [10, 40]
              range_deg: [70, 10]
        """), 7, r"steps\[0\]\.sinusoid\.range_deg: range_deg = \[70\.0, 10\.0\] must be \[low, high\] with low < high$",
                 id="sinusoid-range-reversed"),
    pytest.param(body("  - sinusoid: {current_mA: [10, 40], range_deg: [10, 40, 70]}\n"), 5,
                 r"range_deg = \[10\.0, 40\.0, 70\.0\] must be \[low, high\]", id="sinusoid-range-three-values"),
    pytest.param(body("""\
          - sinusoid:
              current_mA: [40, 10]
        """), 6, r"steps\[0\]\.sinusoid\.current_mA: current_mA = \[40\.0, 10\.0\] must be \[low, high\] with "
                 r"low <= high", id="sinusoid-current-reversed"),
    pytest.param(body("  - pendulum: {release_knee_deg: 150}\n"), 5,
                 r"steps\[0\]\.pendulum\.release_knee_deg = 150 is outside \[-5, 120\] \(angle the leg is let go "
                 r"from, deg\)", id="knee-angle-out-of-range"),
    pytest.param(body("""\
          - push_pull:
              knee_deg:
                - 0
                - 10
                - 135
                - 20
                - 30
        """), 9, r"steps\[0\]\.push_pull\.knee_deg\[2\] = 135 is outside \[-5, 120\]", id="list-item-out-of-range"),
    pytest.param(body("  - push_pull: {knee_deg: [0, 10, 20]}\n"), 5,
                 r"steps\[0\]\.push_pull\.knee_deg needs at least 5 value\(s\), got 3", id="too-few-angles"),
    pytest.param(body("  - pendulum: {drops: 0}\n"), 5, r"steps\[0\]\.pendulum\.drops = 0 is outside \[1, 50\]",
                 id="zero-drops"),

    # above the protocol's own stimulation.max_mA
    pytest.param(body("""\
          - threshold_ramp:
              last_mA: 70
        """, "name: t\nstimulation: {max_mA: 60}\nsteps:\n"), 5,
                 r"steps\[0\]\.threshold_ramp\.last_mA = 70 mA is above the protocol's stimulation\.max_mA = 60$",
                 id="ramp-above-max_mA"),
    pytest.param(body("  - threshold_ramp: {count: 4}\n", "name: t\nstimulation: {max_mA: 60}\nsteps:\n"), 4,
                 r"steps\[0\]\.threshold_ramp\.last_mA = 80 mA is above the protocol's stimulation\.max_mA = 60",
                 id="default-last_mA-above-max_mA"),
    pytest.param("name: t\nsteps:\n  - isometric: {current_mA: 90}\n", 3,
                 r"steps\[0\]\.isometric\.current_mA = 90 mA is above the protocol's stimulation\.max_mA = 80",
                 id="isometric-above-default-max_mA"),
    pytest.param(body("  - fatigue: {current_mA: 81}\n"), 5,
                 r"steps\[0\]\.fatigue\.current_mA = 81 mA is above the protocol's stimulation\.max_mA = 80",
                 id="fatigue-above-max_mA"),
    pytest.param(body("  - sinusoid: {current_mA: [10, 90]}\n"), 5,
                 r"steps\[0\]\.sinusoid\.current_mA = \[10\.0, 90\.0\] reaches above the protocol's "
                 r"stimulation\.max_mA = 80", id="sinusoid-above-max_mA"),

    # levels and models that no earlier step identifies
    pytest.param(body("""\
          - push_pull: {}
          - isometric:
              knee_deg: [10, 40, 70]
              current_mA: saturation
        """), 8, r"steps\[1\]\.isometric\.current_mA = saturation, but no earlier threshold_ramp step identifies it "
                 r"and the subject file has no saturation_mA$", id="saturation-without-ramp"),
    pytest.param(body("""\
          - fatigue: {knee_deg: 60}
          - threshold_ramp: {}
        """), 5, r"steps\[0\]\.fatigue\.current_mA = saturation, but no earlier threshold_ramp", id="ramp-too-late"),
    pytest.param(body("  - isometric: {current_mA: threshold}\n"), 5,
                 r"current_mA = threshold, but no earlier threshold_ramp step identifies it and the subject file has "
                 r"no threshold_mA", id="threshold-without-ramp"),
    pytest.param(body("""\
          - rest: {duration_s: 5}
          - sinusoid:
              period_s: 8
        """), 6, r"steps\[1\]\.sinusoid aims for range_deg from the identified model, but no earlier step identifies "
                 r"passive, recruitment, torque_length and the subject file has no model; give current_mA: "
                 r"\[low, high\] instead$", id="auto-sinusoid-first"),
    pytest.param(body("""\
          - threshold_ramp: {}
          - isometric: {}
          - sinusoid: {}
        """), 7, r"steps\[2\]\.sinusoid aims for range_deg .* identifies passive and", id="auto-sinusoid-no-passive"),

    # names
    pytest.param(body("""\
          - rest: {duration_s: 10}
          - push_pull: {}
          - rest: {duration_s: 20}
        """), 7, r"steps\[2\]: the name 'rest' is already used by steps\[0\]; give each step a distinct name$",
                 id="duplicate-default-step-names"),
    pytest.param(body("""\
          - push_pull: {}
          - rest: {duration_s: 10, name: pause}
          - pendulum: {name: pause}
        """), 7, r"steps\[2\]: the name 'pause' is already used by steps\[1\]", id="duplicate-explicit-step-names"),

    # missing or empty top-level keys
    pytest.param("# a protocol\nsample_rate_Hz: 100\nsteps:\n  - rest: {duration_s: 1}\n", 2,
                 r"name is missing \(protocol name\)$", id="missing-name"),
    pytest.param("name: t\nsample_rate_Hz: 100\n", 1, r"steps is missing \(the steps, in order\)$", id="missing-steps"),
    pytest.param("name: t\nsteps: []\n", 2, r"steps must be a list of at least 1 item\(s\)$", id="empty-steps"),
    pytest.param("name: t\nsteps:\n", 2, r"steps must be a list of at least 1 item\(s\)$", id="null-steps"),
]


@pytest.mark.parametrize("text, line, match", BAD)
def test_bad_protocol(text, line, match):
    with pytest.raises(ProtocolFileError, match=match) as info:
        load(text)
    exc = info.value
    assert exc.line == line, f"reported line {exc.line}, expected {line}: {exc}"
    assert exc.path == PATH
    assert str(exc) == f"{PATH}:{line}: {exc.detail}"


def test_bad_input_is_an_input_error_with_exit_code_2():
    with pytest.raises(InputError) as info:
        load(body("  - rest: {duration_s: -1}\n"))
    assert info.value.exit_code == 2


def test_bad_file_on_disk_names_its_path(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("name: t\nsteps:\n  - rest: {duration_s: 60}\n  - fatigue: {trian_s: 2}\n", encoding="utf-8")
    with pytest.raises(ProtocolFileError) as info:
        load_protocol(path)
    assert str(info.value).startswith(f"{path}:4: unknown key steps[1].fatigue.trian_s")


def test_missing_file(tmp_path):
    with pytest.raises(ProtocolFileError, match="file not found"):
        load_protocol(tmp_path / "nope.yaml")


def test_every_step_kind_names_its_keys_and_source():
    assert list(STEP_KINDS) == ["threshold_ramp", "push_pull", "isometric", "pendulum", "sinusoid", "fatigue",
                                "closed_loop", "contraction", "rest"]
    for kind, spec in STEP_KINDS.items():
        assert spec.name == kind and spec.summary and spec.source and spec.keys and spec.phases, kind
        for key in spec.keys:
            assert key.help, f"{kind}.{key.name} has no help"


def test_every_step_kind_rejects_an_unknown_key():
    for kind in STEP_KINDS:
        with pytest.raises(ProtocolFileError, match=rf"unknown key steps\[0\]\.{kind}\.bogus_key") as info:
            load(body(f"  - {kind}:\n      bogus_key: 1\n"))
        assert info.value.line == 6


# -- what makes dependencies pass ---------------------------------------------------------------

def test_saturation_passes_when_the_subject_file_knows_recruitment():
    text = body("  - isometric: {knee_deg: [10, 40, 70], current_mA: saturation}\n  - fatigue: {}\n")
    with pytest.raises(ProtocolFileError, match="no earlier threshold_ramp"):
        load(text)
    protocol = load(text, known={"recruitment"})
    assert [s.params["current_mA"] for s in protocol.steps] == ["saturation", "saturation"]


def test_saturation_passes_after_a_ramp():
    protocol = load(body("  - threshold_ramp: {}\n  - isometric: {current_mA: threshold}\n"))
    assert protocol.steps[1].params["current_mA"] == "threshold"


def test_auto_sinusoid_passes_after_the_identifying_steps_or_with_a_model():
    after = load(body("  - threshold_ramp: {}\n  - push_pull: {}\n  - isometric: {}\n  - sinusoid: {}\n"))
    assert after.steps[-1].params["current_mA"] is None
    load(body("  - sinusoid: {}\n"), known={"recruitment", "model"})


def test_explicit_sinusoid_needs_nothing():
    protocol = load(body("  - sinusoid: {current_mA: [20, 50], periods: 2}\n"))
    assert protocol.steps[0].params["current_mA"] == [20.0, 50.0]


def test_unique_explicit_names_allow_repeated_kinds():
    protocol = load(body("  - rest: {duration_s: 10, name: before}\n  - rest: {duration_s: 10, name: after-2}\n"))
    assert [s.name for s in protocol.steps] == ["before", "after-2"]
    assert [s.group for s in protocol.steps] == ["01_before", "02_after-2"]
    assert [s.line for s in protocol.steps] == [5, 6]


# -- the built-in protocols ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def identify():
    return load_protocol(builtin_protocol("identify"))


@pytest.mark.parametrize("name", ["identify", "demo"])
def test_builtin_protocols_validate(name):
    protocol = load_protocol(builtin_protocol(name))
    assert protocol.name == name
    assert protocol.sample_rate_Hz == 100.0
    assert protocol.stimulation == {"channel": 1, "frequency_Hz": 35.0, "pulse_width_us": 400.0, "max_mA": 80.0}
    assert len(protocol.sha256) == 64
    assert protocol.text == builtin_protocol(name).read_text(encoding="utf-8")


def test_identify_has_the_source_tests_in_order(identify):
    assert [s.kind for s in identify.steps] == ["threshold_ramp", "push_pull", "isometric", "pendulum", "sinusoid",
                                                "rest", "fatigue"]
    assert [s.name for s in identify.steps] == [s.kind for s in identify.steps]


def test_identify_numbers_are_the_sources(identify):
    ramp, push_pull, isometric, pendulum, sinusoid, rest, fatigue = (s.params for s in identify.steps)
    # Test 1: 20 amplitudes 20-80 mA, 2 s trains, 2 s rest
    assert (ramp["first_mA"], ramp["last_mA"], ramp["count"]) == (20.0, 80.0, 20)
    assert (ramp["train_s"], ramp["rest_s"], ramp["knee_deg"]) == (2.0, 2.0, 60.0)
    # Test 2
    assert push_pull["knee_deg"] == [0, 2.5, 5, 10, 20, 30, 40, 50, 60, 70, 80, 85, 90, 95]
    # Test 3: 7 angles at saturation
    assert isometric["knee_deg"] == [10, 22, 35, 47, 60, 72, 85]
    assert isometric["current_mA"] == "saturation"
    assert (isometric["train_s"], isometric["rest_s"]) == (2.0, 20.0)
    # Test 4
    assert (pendulum["release_knee_deg"], pendulum["drops"], pendulum["record_s"]) == (5.0, 3, 10.0)
    # Test 5: 8 s period aiming at 10-70 deg, amplitude from the model
    assert (sinusoid["period_s"], sinusoid["periods"]) == (8.0, 5)
    assert sinusoid["range_deg"] == [10.0, 70.0]
    assert sinusoid["current_mA"] is None
    assert rest["duration_s"] == 300.0
    # 3.4.1: 10 x 1 s potentiation with 10 s rest, 180 s fatigue, 1 s trains every 10 s
    assert fatigue["current_mA"] == "saturation"
    assert (fatigue["potentiation_trains"], fatigue["potentiation_train_s"], fatigue["potentiation_rest_s"]) == \
        (10, 1.0, 10.0)
    assert fatigue["fatigue_s"] == 180.0
    assert (fatigue["recovery_trains"], fatigue["recovery_train_s"], fatigue["recovery_every_s"]) == (30, 1.0, 10.0)
    assert fatigue["knee_deg"] == 60.0


def test_step_lines_point_into_the_file(identify):
    lines = builtin_protocol("identify").read_text(encoding="utf-8").splitlines()
    for step in identify.steps:
        assert lines[step.line - 1].strip().startswith(f"- {step.kind}:")


# -- compiled plans, checked by hand ------------------------------------------------------------

RATE = 100
THRESHOLD, SATURATION = 23.2, 76.8


@pytest.fixture
def ctx():
    return PlanContext(RATE, threshold_mA=THRESHOLD, saturation_mA=SATURATION)


def phases(plan):
    return [plan.phase_names[i] for i in plan.phase]


def test_ramp_plan(identify, ctx):
    plan = compile_step(identify.steps[0], ctx)
    lead, train, rest = 3 * RATE, 2 * RATE, 2 * RATE
    assert plan.n == lead + 20 * (train + rest) == 8300
    assert plan.duration_s(RATE) == 3 + 20 * (2 + 2)
    amplitudes = np.linspace(20, 80, 20)
    expected = np.zeros(plan.n)
    segment = np.full(plan.n, -1)
    names = ["lead"] * lead
    for i, amplitude in enumerate(amplitudes):
        start = lead + i * (train + rest)
        expected[start:start + train] = amplitude
        segment[start:start + train + rest] = i
        names += ["train"] * train + ["rest"] * rest
    np.testing.assert_array_equal(plan.current_mA, expected)
    np.testing.assert_array_equal(plan.segment, segment)
    assert phases(plan) == names
    np.testing.assert_array_equal(plan.lock_knee_rad, np.full(plan.n, math.radians(60)))
    np.testing.assert_allclose(plan.notes["currents_mA"], amplitudes)
    assert plan.current_mA.max() == 80.0
    assert np.count_nonzero(plan.current_mA) == 20 * train


def test_push_pull_plan(identify, ctx):
    plan = compile_step(identify.steps[1], ctx)
    angles = [0, 2.5, 5, 10, 20, 30, 40, 50, 60, 70, 80, 85, 90, 95]
    settle, hold = 150, 300
    assert plan.n == len(angles) * (settle + hold) == 6300
    assert not plan.current_mA.any()
    for i, angle in enumerate(angles):
        part = slice(i * (settle + hold), (i + 1) * (settle + hold))
        np.testing.assert_array_equal(plan.lock_knee_rad[part], math.radians(angle))
        np.testing.assert_array_equal(plan.segment[part], i)
        assert phases(plan)[part] == ["settle"] * settle + ["hold"] * hold


def test_isometric_plan_at_saturation(identify, ctx):
    plan = compile_step(identify.steps[2], ctx)
    angles = [10, 22, 35, 47, 60, 72, 85]
    settle, baseline, train, rest = 150, 100, 200, 2000
    per = settle + baseline + train + rest
    assert plan.n == 7 * per == 17150
    expected = np.zeros(plan.n)
    for i, angle in enumerate(angles):
        start = i * per
        expected[start + settle + baseline:start + settle + baseline + train] = SATURATION
        np.testing.assert_array_equal(plan.lock_knee_rad[start:start + per], math.radians(angle))
        assert phases(plan)[start:start + per] == (["settle"] * settle + ["baseline"] * baseline + ["train"] * train
                                                   + ["rest"] * rest)
    np.testing.assert_array_equal(plan.current_mA, expected)
    assert plan.notes["current_mA"] == SATURATION


def test_pendulum_plan_swings_free_and_holds_at_release(identify, ctx):
    plan = compile_step(identify.steps[3], ctx)
    hold, swing = 200, 1000
    assert plan.n == 3 * (hold + swing)
    assert not plan.current_mA.any()
    for i in range(3):
        start = i * (hold + swing)
        held = plan.lock_knee_rad[start:start + hold]
        free = plan.lock_knee_rad[start + hold:start + hold + swing]
        np.testing.assert_array_equal(held, math.radians(5))
        assert np.isnan(free).all()
        assert phases(plan)[start:start + hold + swing] == ["hold"] * hold + ["swing"] * swing
        np.testing.assert_array_equal(plan.segment[start:start + hold + swing], i)


def test_sinusoid_plan_with_explicit_currents(ctx):
    protocol = load(body("  - sinusoid: {current_mA: [20, 50], period_s: 8, periods: 2, settle_s: 5}\n"))
    plan = compile_step(protocol.steps[0], ctx)
    settle, n = 500, 2 * 800
    assert plan.n == settle + n
    assert np.isnan(plan.lock_knee_rad).all()                       # the leg is free throughout
    assert not plan.current_mA[:settle].any()
    t = np.arange(n) / RATE
    np.testing.assert_allclose(plan.current_mA[settle:], 20 + 30 * 0.5 * (1 - np.cos(2 * np.pi * t / 8)), atol=1e-12)
    assert plan.current_mA[settle] == 20.0                          # low at the start of each period
    assert plan.current_mA[settle + 400] == pytest.approx(50.0)     # high half a period later
    assert plan.current_mA[settle + 800] == pytest.approx(20.0)
    assert (plan.notes["low_mA"], plan.notes["high_mA"]) == (20.0, 50.0)


def test_sinusoid_plan_from_the_model(identify):
    def hold(phi_rad):          # a made-up model: more stimulation holds the leg more extended
        return 0.9 - 0.8 * phi_rad / (math.pi / 2)

    ctx = PlanContext(RATE, THRESHOLD, SATURATION, hold_stimulation=hold)
    plan = compile_step(identify.steps[4], ctx)
    settle, n = 500, 5 * 800
    assert plan.n == settle + n
    u_low, u_high = 0.9 - 0.8 * 70 / 90, 0.9 - 0.8 * 10 / 90         # flexed end, extended end
    t = np.arange(n) / RATE
    u = u_low + (u_high - u_low) * 0.5 * (1 - np.cos(2 * np.pi * t / 8))
    np.testing.assert_allclose(plan.current_mA[settle:], THRESHOLD + u * (SATURATION - THRESHOLD), rtol=1e-12)
    assert plan.notes["u_low"] == pytest.approx(u_low) and plan.notes["u_high"] == pytest.approx(u_high)
    assert plan.notes["low_mA"] == pytest.approx(THRESHOLD + u_low * (SATURATION - THRESHOLD))
    assert plan.notes["high_mA"] == pytest.approx(THRESHOLD + u_high * (SATURATION - THRESHOLD))
    assert np.isnan(plan.lock_knee_rad).all()


def test_sinusoid_plan_clips_the_model_to_zero_and_one():
    protocol = load(body("  - sinusoid: {periods: 1}\n"), known={"recruitment", "model"})
    ctx = PlanContext(RATE, THRESHOLD, SATURATION, hold_stimulation=lambda phi: 1.5 - 2.0 * phi)
    plan = compile_step(protocol.steps[0], ctx)
    assert plan.notes["u_high_planned"] == pytest.approx(1.5 - 2.0 * math.radians(10))
    assert plan.notes["u_low_planned"] == pytest.approx(1.5 - 2.0 * math.radians(70))   # below 0
    assert (plan.notes["u_low"], plan.notes["u_high"]) == (0.0, 1.0)
    stim = plan.current_mA[500:]
    assert stim[0] == 0.0                                     # u = 0 sends no current, not the threshold
    assert stim.max() == pytest.approx(SATURATION)
    assert not ((stim > 0) & (stim < THRESHOLD)).any()        # never a sub-threshold current


def test_sinusoid_without_a_model_raises_or_is_nan_in_a_dry_run(identify, ctx):
    with pytest.raises(InputError, match="the sinusoid needs the model identified so far"):
        compile_step(identify.steps[4], ctx)
    dry = compile_step(identify.steps[4], PlanContext(RATE), dry=True)
    assert np.isnan(dry.current_mA[500:]).all() and not dry.current_mA[:500].any()


def test_rest_plan(identify, ctx):
    plan = compile_step(identify.steps[5], ctx)
    assert plan.n == 300 * RATE
    assert not plan.current_mA.any() and np.isnan(plan.lock_knee_rad).all()
    locked = compile_step(load(body("  - rest: {duration_s: 2.5, knee_deg: 30}\n")).steps[0], ctx)
    assert locked.n == 250
    np.testing.assert_array_equal(locked.lock_knee_rad, math.radians(30))


def test_fatigue_plan(identify, ctx):
    plan = compile_step(identify.steps[6], ctx)
    settle, pot, pot_rest, fat, rec, rec_rest = 300, 100, 1000, 18000, 100, 900
    assert plan.n == settle + 10 * (pot + pot_rest) + fat + 30 * (rec + rec_rest) == 59300
    stimulated = plan.current_mA > 0
    assert np.count_nonzero(stimulated) == 10 * pot + fat + 30 * rec == 22000
    np.testing.assert_array_equal(plan.current_mA[stimulated], SATURATION)
    np.testing.assert_array_equal(plan.lock_knee_rad, math.radians(60))
    expected = ["settle"] * settle
    for _ in range(10):
        expected += ["potentiation_train"] * pot + ["potentiation_rest"] * pot_rest
    expected += ["fatigue_train"] * fat
    for _ in range(30):
        expected += ["recovery_train"] * rec + ["recovery_rest"] * rec_rest
    assert phases(plan) == expected
    # trains are numbered in order: 10 potentiation, the fatigue train, 30 recovery trains
    assert plan.segment[0] == -1
    assert sorted(set(plan.segment[stimulated].tolist())) == list(range(41))
    fatigue_start = settle + 10 * (pot + pot_rest)
    assert (plan.segment[fatigue_start:fatigue_start + fat] == 10).all()
    # recovery trains start every 10 s
    starts = np.flatnonzero(np.diff(np.r_[0, (np.asarray(phases(plan)) == "recovery_train").astype(int)]) == 1)
    np.testing.assert_array_equal(np.diff(starts), 10 * RATE)


def test_fatigue_plan_with_a_fixed_current(ctx):
    protocol = load(body("  - fatigue: {current_mA: 55, potentiation_trains: 0, fatigue_s: 10, recovery_trains: 2}\n"))
    plan = compile_step(protocol.steps[0], PlanContext(RATE))    # a number needs no identified level
    assert plan.n == 300 + 1000 + 2 * 1000
    assert np.count_nonzero(plan.current_mA) == 1000 + 2 * 100
    assert set(plan.current_mA.tolist()) == {0.0, 55.0}


@pytest.mark.parametrize("index", [2, 6])
def test_saturation_resolves_to_the_context(identify, index):
    plan = compile_step(identify.steps[index], PlanContext(RATE, threshold_mA=30.0, saturation_mA=61.5))
    assert set(plan.current_mA[plan.current_mA > 0].tolist()) == {61.5}
    assert plan.notes["current_mA"] == 61.5


@pytest.mark.parametrize("index", [2, 6])
def test_unknown_saturation_raises_input_error(identify, index):
    with pytest.raises(InputError, match="current_mA = saturation: the saturation current is not known yet"):
        compile_step(identify.steps[index], PlanContext(RATE, threshold_mA=30.0))
    dry = compile_step(identify.steps[index], PlanContext(RATE), dry=True)
    assert np.isnan(dry.current_mA).any()


def test_threshold_resolves_to_the_context():
    protocol = load(body("  - isometric: {current_mA: threshold, knee_deg: [10, 20, 30]}\n"), known={"recruitment"})
    plan = compile_step(protocol.steps[0], PlanContext(RATE, threshold_mA=27.0, saturation_mA=70.0))
    assert set(plan.current_mA[plan.current_mA > 0].tolist()) == {27.0}
    with pytest.raises(InputError, match="threshold current is not known"):
        compile_step(protocol.steps[0], PlanContext(RATE, saturation_mA=70.0))


def test_plans_follow_the_sample_rate():
    text = body("  - threshold_ramp: {count: 3, train_s: 0.5, rest_s: 1, average_last_s: 0.5, lead_s: 2}\n",
                "name: t\nsample_rate_Hz: 50\nsteps:\n")
    protocol = load(text)
    plan = compile_step(protocol.steps[0], PlanContext(protocol.sample_rate_Hz))
    assert plan.n == 50 * (2 + 3 * 1.5)
    assert np.count_nonzero(plan.current_mA) == 3 * 25
    np.testing.assert_array_equal(np.unique(plan.current_mA[plan.current_mA > 0]), [20.0, 50.0, 80.0])


# -- the dry-run summary ------------------------------------------------------------------------

def test_summarize_identify(identify):
    summary = summarize(identify)
    by_hand = {
        "threshold_ramp": 3 + 20 * (2 + 2),                       # default lead_s 3
        "push_pull": 14 * (1.5 + 3),
        "isometric": 7 * (1.5 + 1 + 2 + 20),                      # default settle 1.5, baseline 1
        "pendulum": 3 * (2 + 10),                                 # default hold 2
        "sinusoid": 5 + 5 * 8,                                    # default settle 5
        "rest": 300,
        "fatigue": 3 + 10 * (1 + 10) + 180 + 30 * 10,             # default settle 3
    }
    assert [s.kind for s in summary.steps] == list(by_hand)
    for line in summary.steps:
        assert line.duration_s == pytest.approx(by_hand[line.kind]), line.kind
    assert summary.duration_s == pytest.approx(1291.5) == sum(by_hand.values())
    assert summary.peak_mA == 80.0
    assert summary.peak_text.startswith("80 mA")
    assert "saturation" in summary.peak_text
    assert [s.peak for s in summary.steps][:2] == ["80 mA", "-"]
    assert summary.steps[2].peak == "saturation (<= 80 mA)"
    assert summary.steps[0].test == "Test 1, 2.2.2"


def test_summarize_explicit_protocol():
    protocol = load(body("  - sinusoid: {current_mA: [10, 35], periods: 2}\n  - rest: {duration_s: 7}\n"))
    summary = summarize(protocol)
    assert summary.duration_s == pytest.approx(5 + 16 + 7)
    assert summary.peak_mA == pytest.approx(35.0)
    assert summary.peak_text == "35 mA"
