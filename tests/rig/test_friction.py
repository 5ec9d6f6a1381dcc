"""The friction feed-forward F_ff(v) of DESIGN.md."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.friction import friction_feedforward_n, friction_feedforward_n_array


@pytest.mark.parametrize(
    ("v_m_s", "expected_n"),
    [
        (-0.1, 20.0),  # paying out: the static value, as in the source
        (0.0, 20.0),
        (0.01, 20.0),  # the threshold itself is still static
        (0.1, 16.061),  # 54.71 * 0.1 + 10.59 = 5.471 + 10.59
        (0.2, 21.532),  # 54.71 * 0.2 + 10.59 = 10.942 + 10.59
    ],
)
def test_values(v_m_s, expected_n):
    assert friction_feedforward_n(v_m_s) == pytest.approx(expected_n, abs=1e-12)
    assert friction_feedforward_n_array(np.array([v_m_s]))[0] == pytest.approx(expected_n, abs=1e-12)


def test_step_down_just_above_threshold():
    # static 20 N; kinetic 54.71 * 0.0100001 + 10.59 = 0.547105471 + 10.59 = 11.137105471 N just above
    assert friction_feedforward_n(0.0100001) == pytest.approx(11.137105471, abs=1e-9)


@given(st.floats(-1.0, 1.0, allow_nan=False))
def test_scalar_equals_vectorised(v):
    assert friction_feedforward_n(v) == friction_feedforward_n_array(np.array([v]))[0]


def test_reidentified_parameters():
    f = friction_feedforward_n_array(np.array([0.0, 0.1]), static_n=15.0, viscous_kg_s=50.0, offset_n=2.0)
    assert f == pytest.approx([15.0, 7.0])
