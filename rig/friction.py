"""Friction feed-forward of the cable in its sheath (used by the DFF controller).

    F_ff(v) = 20 N                           if v <= 0.01 m/s
    F_ff(v) = 54.71 kg/s * v + 10.59 N       otherwise

``v`` is the cable pulling speed (m/s, positive = pulling in), estimated from the
motor speed. Source: the study's friction identification (DESIGN.md "Friction
model of the cable in its sheath"): a 500 g weight pulled at 27 constant speeds
from 0.0012 to 0.22 m/s gives the viscous line; the break-away current gives the
static value. ``analysis.friction_id`` refits both from a friction-id session.

Caveats (why this is a feed-forward, not a plant model):
- Identified while pulling only; for ``v <= 0.01`` (including paying out,
  v < 0) the static value applies, as in the source. Paying out, real friction
  opposes the motion and would call for *less* motor force.
- The step at 0.01 m/s (20 N -> 11.14 N) is the source's static/kinetic split.
- Static friction in the real sheath varied by a factor of about 2.5 between
  trials, grows with cable tension (capstan-like, ~exp(mu * wrap angle)), and
  changes with sheath length and curvature: a constant 20 N is a mean.
- The constant 10.59 N is mostly capstan loss at the identification's working
  tension, not a tension-independent constant.
"""
from __future__ import annotations

import numba
import numpy as np

FRICTION_STATIC_N = 20.0  # applied at or below the speed threshold
FRICTION_SPEED_THRESHOLD_M_S = 0.01
FRICTION_VISCOUS_KG_S = 54.71  # slope of the viscous line (N per m/s)
FRICTION_OFFSET_N = 10.59  # intercept of the viscous line


@numba.njit(cache=True)
def friction_feedforward_n(cable_speed_m_s: float) -> float:
    """F_ff(v) of the module docstring (N) for one cable speed (m/s)."""
    if cable_speed_m_s <= FRICTION_SPEED_THRESHOLD_M_S:
        return FRICTION_STATIC_N
    return FRICTION_VISCOUS_KG_S * cable_speed_m_s + FRICTION_OFFSET_N


def friction_feedforward_n_array(
    cable_speed_m_s: np.ndarray,
    *,
    static_n: float = FRICTION_STATIC_N,
    threshold_m_s: float = FRICTION_SPEED_THRESHOLD_M_S,
    viscous_kg_s: float = FRICTION_VISCOUS_KG_S,
    offset_n: float = FRICTION_OFFSET_N,
) -> np.ndarray:
    """Vectorised F_ff(v) (N); the keyword arguments allow a re-identified model
    (e.g. from `analysis.friction_id`) to be drawn against the default."""
    v = np.asarray(cable_speed_m_s, dtype=np.float64)
    return np.where(v <= threshold_m_s, static_n, viscous_kg_s * v + offset_n)
