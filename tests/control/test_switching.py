"""The switching controller's discrete super-twisting step (implicit, module docstring of fesrun.control.switching)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st

from fesrun.control.registry import CONTROLLERS
from fesrun.control.switching import implicit_sta_step, phi1, phi2
from fesrun.errors import InputError
from fesrun.io.subjects import find_virtual_subject, load_subject

H, K1, K2, K3 = 0.01, 0.58, 97.6, 59.6        # 100 Hz, Table 5.2


@settings(max_examples=300, deadline=None)
@given(st.floats(-50.0, 50.0), st.floats(-500.0, 500.0), st.floats(1e-4, 0.05))
def test_the_step_solves_the_backward_euler_equations(s, e0, h):
    u3, e0_next, s_next = implicit_sta_step(s, e0, h, K1, K2, K3)
    assert s_next == pytest.approx(s + h * u3, abs=1e-9)                              # s+ = s + h u3
    if s_next != 0.0:
        assert e0_next == pytest.approx(e0 - h * K2 * phi2(s_next, K3), rel=1e-9, abs=1e-9)
        assert u3 == pytest.approx(-K1 * phi1(s_next, K3) + e0_next, rel=1e-7, abs=1e-7)
    else:                                                  # sign(0) in [-1, 1]: e0 moves by at most h k2 / 2
        assert abs(e0_next - e0) <= 0.5 * h * K2 + 1e-9


def test_at_100_hz_the_implicit_step_reaches_the_surface_where_explicit_euler_diverges():
    """The nominal loop s' = u3 (eq. 5.18): Table 5.2's gains at 10 ms."""
    s, e0 = 0.5, 0.0
    for _ in range(200):
        u3, e0, s = implicit_sta_step(s, e0, H, K1, K2, K3)
    assert s == 0.0 and abs(e0) < 1e-9
    s, e0 = 0.5, 0.0
    for _ in range(40):                                   # explicit Euler of eq. 5.19 at the same rate
        u3 = -K1 * phi1(s, K3) + e0
        s, e0 = s + H * u3, e0 - H * K2 * phi2(s, K3)
    assert abs(s) > 1e3 or not math.isfinite(s)


def test_a_switching_band_the_wrong_way_round_is_refused():
    subject = load_subject(find_virtual_subject("SCI2"))
    spec = CONTROLLERS["switching"]
    settings = {k.name: k.default for k in spec.keys} | {"to_motor_below": 0.9, "to_fes_at": 0.5}
    with pytest.raises(InputError, match="to_fes_at = 0.5 must be above to_motor_below = 0.9"):
        spec.build(subject, 0.01, settings)


def test_a_subject_without_a_motor_is_refused():
    subject = load_subject(find_virtual_subject("P1"))
    for name in ("switching", "dca"):
        spec = CONTROLLERS[name]
        with pytest.raises(InputError, match=r"has no knee motor \(a motor section\)"):
            spec.build(subject, 0.01, {k.name: k.default for k in spec.keys})
