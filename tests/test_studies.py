"""Study files (the comparison-studies issue): validation with file:line, and the declared order of trials."""

from __future__ import annotations

from pathlib import Path

import pytest

from fesrun.errors import ProtocolFileError
from fesrun.protocol.study import load_study, trial_order

STUDIES = Path(__file__).resolve().parents[1] / "protocols" / "studies"
GOOD = """\
study: s1
protocol: tracking-30s
conditions:
  fc: {controller: fc}
  pd: {controller: pd, settings: {kp: 1.9}}
legs: [RL, LL]
repetitions: 3
order: randomised
seed: 7
metrics: [ssrms_deg, rms_deg]
comparisons: [[fc, pd]]
"""


def study(tmp_path, text, name="s.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return load_study(path)


def test_the_shipped_studies_load_with_their_protocols():
    s35 = load_study(STUDIES / "section-3.5.yaml")
    assert (s35.protocol.name, s35.repetitions, s35.legs, s35.comparisons) == ("tracking-30s", 5, ("RL", "LL"),
                                                                                (("fc", "pd"),))
    s43 = load_study(STUDIES / "section-4.3.yaml")
    assert s43.protocol.name == "fatigue-comparison" and "ntti_s" in s43.metrics


@pytest.mark.parametrize("old, new, line, message", [
    ("  pd: {controller: pd, settings: {kp: 1.9}}", "  pd: {controller: pdx}", 5, "conditions.pd.controller = 'pdx' is not a controller"),
    ("repetitions: 3", "repetitions: 0", 7, "repetitions"),
    ("metrics: [ssrms_deg, rms_deg]", "metrics: [ssrms_deg, ntti_s]", 10, "metrics[1] = 'ntti_s' is not a figure tracking-30s produces"),
    ("comparisons: [[fc, pd]]", "comparisons: [[fc, pid]]", 11, "'pid' is not a condition of this study"),
    ("comparisons: [[fc, pd]]", "comparisons: [[fc, fc]]", 11, "compares 'fc' with itself"),
    ("protocol: tracking-30s", "protocol: ../tracking-30s.yaml", 2, "leaves the study's folder"),
    ("protocol: tracking-30s", "protocol: tracking-31s", 2, "no built-in protocol 'tracking-31s'"),
    ("protocol: tracking-30s", "protocol: identify", 2, "identify"),
    ("  pd: {controller: pd, settings: {kp: 1.9}}", "  pd: {controller: pd, settings: {kpp: 1.9}}", 5, "kpp"),
    ("  pd: {controller: pd, settings: {kp: 1.9}}\n", "", 3, "at least two conditions"),
    ("order: randomised", "order: shuffled", 8, "is not one of fixed, randomised, counterbalanced"),
    ("legs: [RL, LL]", "legs: [RL, RL]", 6, "RL is named twice"),
])
def test_a_bad_study_is_refused_at_its_line(tmp_path, old, new, line, message):
    assert old in GOOD
    with pytest.raises(ProtocolFileError) as err:
        study(tmp_path, GOOD.replace(old, new))
    text = str(err.value)
    assert message in text, text
    if "identify" not in new:                      # (a protocol's own error is at the protocol's line)
        assert text.startswith(f"{tmp_path / 's.yaml'}:{line}:"), text


def test_a_protocol_in_the_studys_folder_may_be_named(tmp_path):
    (tmp_path / "mine.yaml").write_text((STUDIES.parent / "tracking-30s.yaml").read_text())
    assert study(tmp_path, GOOD.replace("protocol: tracking-30s", "protocol: mine.yaml")).protocol.name == "tracking-30s"


def test_the_randomised_order_is_reproducible_and_holds_every_trial_once(tmp_path):
    s = study(tmp_path, GOOD)
    first = trial_order(s, 0, "RL")
    assert first == trial_order(study(tmp_path, GOOD, "again.yaml"), 0, "RL")          # from the recorded seed
    assert sorted(first) == sorted((c, r) for c in ("fc", "pd") for r in (1, 2, 3))
    for name in ("fc", "pd"):                         # each condition's repetitions numbered as they run
        assert [r for c, r in first if c == name] == [1, 2, 3]
    others = {tuple(trial_order(s, i, leg)) for i in range(4) for leg in ("RL", "LL")}
    assert len(others) > 1                            # participants and legs get their own orders
    reseeded = study(tmp_path, GOOD.replace("seed: 7", "seed: 8"), "b.yaml")
    assert any(trial_order(reseeded, i, "RL") != trial_order(s, i, "RL") for i in range(4))   # the seed decides


def test_fixed_and_counterbalanced_orders(tmp_path):
    fixed = study(tmp_path, GOOD.replace("order: randomised", "order: fixed"))
    assert trial_order(fixed, 3, "LL") == [("fc", 1), ("pd", 1), ("fc", 2), ("pd", 2), ("fc", 3), ("pd", 3)]
    balanced = study(tmp_path, GOOD.replace("order: randomised", "order: counterbalanced"), "c.yaml")
    firsts = [trial_order(balanced, i, "RL")[0][0] for i in range(4)]
    assert firsts == ["fc", "pd", "fc", "pd"]         # each condition first equally often across participants


def test_the_randomised_order_is_pinned_whatever_numpys_version(tmp_path):
    """The shuffle is fesrun's own (a hash of seed, participant, leg and place): these orders are the
    recorded seed's for good, so a study resumed after an upgrade keeps its order."""
    s = study(tmp_path, GOOD)
    assert trial_order(s, 0, "RL") == [("fc", 1), ("fc", 2), ("fc", 3), ("pd", 1), ("pd", 2), ("pd", 3)]
    assert trial_order(s, 1, "LL") == [("pd", 1), ("fc", 1), ("fc", 2), ("fc", 3), ("pd", 2), ("pd", 3)]
