"""RigConfig and friends are validated when made; messages name the field, the value and the accepted range."""
from __future__ import annotations

import json
import math

import pytest

from rig.config import (
    Anthropometrics,
    CableGeometry,
    ConfigError,
    ControllerGains,
    GAModelConfig,
    RigConfig,
)


def problems_of(make) -> list[str]:
    with pytest.raises(ConfigError) as info:
        make()
    assert str(info.value) == "; ".join(info.value.problems)
    return info.value.problems


def test_defaults_are_valid():
    RigConfig()
    GAModelConfig()
    Anthropometrics()
    CableGeometry()
    ControllerGains()


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda: RigConfig(assistance=1.5), "config.assistance = 1.5: accepted 0 to 1"),
        (lambda: RigConfig(force_limit_n=300.0), "config.force_limit_n = 300.0: accepted 1 to 220 N"),
        (lambda: RigConfig(pretension_n=-1.0), "config.pretension_n = -1.0: accepted 0 to 20 N"),
        (lambda: RigConfig(speed_limit_m_s=2.0), "config.speed_limit_m_s = 2.0: accepted 0.01 to 1 m/s"),
        (lambda: RigConfig(telemetry_rate_hz=20), "config.telemetry_rate_hz = 20: accepted 50 to 1000 Hz"),
        (lambda: RigConfig(telemetry_rate_hz=200.0), "config.telemetry_rate_hz = 200.0: accepted an integer 50 to 1000 Hz"),
        (lambda: RigConfig(controller="PID"), "config.controller = 'PID': accepted one of unpowered, DF, DFF, IF, position, speed, open_force"),
        (lambda: RigConfig(end_effector="wall"), "config.end_effector = 'wall': accepted one of fixed, friction_weight, pendulum, suit"),
        (lambda: RigConfig(reference_source="ga_model"), "config.ga_model = None: required when reference_source is 'ga_model'"),
        (lambda: ControllerGains(p=-1.0), "gains.p = -1.0: accepted 0 to 10000"),
        (lambda: ControllerGains(k_s_m=2.0), "gains.k_s_m = 2.0: accepted 0 to 1 m/rad"),
        (lambda: Anthropometrics(body_mass_kg=10.0), "anthropometrics.body_mass_kg = 10.0: accepted 20 to 250 kg"),
        (lambda: Anthropometrics(height_m=3.0), "anthropometrics.height_m = 3.0: accepted 1 to 2.5 m"),
        (lambda: Anthropometrics(sex="x"), "anthropometrics.sex = 'x': accepted one of male, female"),
        (lambda: CableGeometry(a_m=0.0), "geometry.a_m = 0.0: accepted 0.01 to 1 m"),
        (lambda: CableGeometry(phi_rad=2.0), "geometry.phi_rad = 2.0: accepted 0 to 1.5708 rad"),
        (lambda: GAModelConfig(min_angle_deg=60.0), "ga_model.min_angle_deg = 60.0: accepted 0 to 45 deg"),
        (lambda: GAModelConfig(kind="spline"), "ga_model.kind = 'spline': accepted one of geometric, fitted"),
        (lambda: GAModelConfig(gravity_torque_max_nm=-1.0), "ga_model.gravity_torque_max_nm = -1.0: accepted 0 to 100 N m"),
    ],
)
def test_message_names_field_value_and_range(make, expected):
    assert expected in problems_of(make)


@pytest.mark.parametrize("bad", [math.nan, math.inf, True, "0.5", None])
def test_non_numbers_are_rejected(bad):
    (problem,) = problems_of(lambda: RigConfig(assistance=bad))
    assert problem.startswith(f"config.assistance = {bad!r}: accepted 0 to 1")


def test_all_problems_are_reported_at_once():
    problems = problems_of(lambda: RigConfig(assistance=2.0, force_limit_n=500.0, telemetry_rate_hz=5))
    assert [p.split(" =")[0] for p in problems] == ["config.assistance", "config.force_limit_n", "config.telemetry_rate_hz"]


def test_pretension_must_be_below_force_limit():
    (problem,) = problems_of(lambda: RigConfig(pretension_n=10.0, force_limit_n=8.0))
    assert problem == "config.pretension_n = 10.0: must be below force_limit_n (8.0 N)"


@pytest.mark.parametrize("params", [None, (1.0, 2.0), (1.0, 2.0, 3.0, 4.0, 5.0, math.nan)])
def test_fitted_model_needs_six_finite_numbers(params):
    (problem,) = problems_of(lambda: GAModelConfig(kind="fitted", fitted_params=params))
    assert problem == f"ga_model.fitted_params = {params!r}: accepted six finite numbers (a1, b1, b2, c, d1, d2)"


def test_round_trip_through_json():
    config = RigConfig(
        controller="IF",
        gains=ControllerGains(p=0.01, i=0.1, k_s_m=0.05, dff_reference_feedforward=False),
        reference_source="ga_model",
        ga_model=GAModelConfig(
            kind="fitted",
            gravity_torque_max_nm=8.5,
            geometry=CableGeometry(0.1, 0.22, 0.3),
            fitted_params=(80.0, 0.1, 0.2, 0.3, 0.9, 0.4),
            anthropometrics=Anthropometrics(65.0, 1.71, "female"),
            min_angle_deg=7.0,
        ),
        assistance=0.5,
        end_effector="suit",
    )
    assert RigConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    assert RigConfig.from_dict(RigConfig().to_dict()) == RigConfig()


def test_from_dict_validates_too():
    d = RigConfig().to_dict()
    d["assistance"] = 7.0
    assert "config.assistance = 7.0: accepted 0 to 1" in problems_of(lambda: RigConfig.from_dict(d))


def test_from_dict_ignores_unknown_keys_at_every_level_and_defaults_missing_ones():
    d = RigConfig(gains=ControllerGains(p=1.0), reference_source="ga_model", ga_model=GAModelConfig()).to_dict()
    d["future_top"] = 1
    d["gains"]["future_knob"] = 2
    d["ga_model"]["geometry"]["future_length_m"] = 3
    config = RigConfig.from_dict(d)
    assert config.gains == ControllerGains(p=1.0)
    assert config.ga_model == GAModelConfig()
    assert RigConfig.from_dict({"reference_source": "ga_model", "ga_model": {"kind": "geometric"}}).ga_model == GAModelConfig()
