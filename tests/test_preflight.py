"""Preflight rules: parameters in, verdicts out (gcs/mission/preflight.py)."""

from __future__ import annotations

import math

import pytest

from gcs.config import ConfigError, config_with, default_config
from gcs.mission.preflight import PARAMETERS, Level, check_parameters, refusal, table

CFG = default_config()  # body_rate_max_radps 8.0, offboard loss 0.1 .. 0.5 s

GOOD = {"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 4, "COM_RC_IN_MODE": 4, "EKF2_EV_CTRL": 11,
        "MC_ROLLRATE_MAX": 720.0, "MC_PITCHRATE_MAX": 720.0}
PX4_DEFAULTS = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "COM_RC_IN_MODE": 3, "EKF2_EV_CTRL": 0,
                "MC_ROLLRATE_MAX": 220.0, "MC_PITCHRATE_MAX": 220.0}


def levels(params, cfg=CFG) -> dict[str, Level]:
    return {v.name: v.level for v in check_parameters(params, cfg)}


def with_(**kw):
    return {**GOOD, **kw}


def test_a_vehicle_set_up_as_the_readme_says_may_fly():
    verdicts = check_parameters(GOOD, CFG)
    assert [v.name for v in verdicts] == list(PARAMETERS)
    assert all(v.level is Level.OK for v in verdicts)
    assert refusal(verdicts) is None


def test_px4_defaults_rule_the_flight_out_with_one_sentence():
    verdicts = check_parameters(PX4_DEFAULTS, CFG)
    lv = {v.name: v.level for v in verdicts}
    assert lv == {"COM_OF_LOSS_T": Level.REFUSE, "COM_OBL_RC_ACT": Level.WARN, "COM_RC_IN_MODE": Level.WARN,
                  "EKF2_EV_CTRL": Level.REFUSE, "MC_ROLLRATE_MAX": Level.REFUSE, "MC_PITCHRATE_MAX": Level.REFUSE}
    sentence = refusal(verdicts)
    assert sentence.startswith("refusing to arm: COM_OF_LOSS_T is 1 s") and sentence.endswith("above).")
    assert "and 3 more problems" in sentence and ". " not in sentence and "\n" not in sentence  # one sentence


@pytest.mark.parametrize("deg, level", [(458.0, Level.REFUSE), (458.4, Level.WARN), (220.0, Level.REFUSE),
                                        (687.5, Level.WARN), (687.6, Level.OK), (1800.0, Level.OK)])
def test_rate_limits_compare_degrees_with_the_config_radians(deg, level):
    # 8 rad/s = 458.37 deg/s: the parameter is in deg/s, the config in rad/s
    for name in ("MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX"):
        v = {x.name: x for x in check_parameters(with_(**{name: deg}), CFG)}[name]
        assert v.level is level
        if level is Level.REFUSE:
            assert f"{deg:g} deg/s ({math.radians(deg):.2f} rad/s)" in v.reason and "8 rad/s" in v.reason


def test_rate_limit_follows_the_config():
    cfg = config_with(CFG, vehicle__body_rate_max_radps=2.5)  # commands up to 3.75 rad/s = 214.9 deg/s
    assert levels(with_(MC_ROLLRATE_MAX=220.0, MC_PITCHRATE_MAX=220.0), cfg)["MC_ROLLRATE_MAX"] is Level.OK
    cfg = config_with(CFG, vehicle__body_rate_max_radps=3.0)  # 4.5 rad/s = 257.8 deg/s
    assert levels(with_(MC_ROLLRATE_MAX=220.0, MC_PITCHRATE_MAX=220.0), cfg)["MC_ROLLRATE_MAX"] is Level.WARN


def test_a_rate_limit_below_the_command_clamp_warns_with_both_figures():
    # 8 rad/s planned, 12 rad/s commanded at most (1.5x); 600 deg/s = 10.47 rad/s lies between
    v = {x.name: x for x in check_parameters(with_(MC_PITCHRATE_MAX=600.0), CFG)}["MC_PITCHRATE_MAX"]
    assert v.level is Level.WARN
    assert "600 deg/s (10.47 rad/s)" in v.reason and "8 rad/s" in v.reason and "12 rad/s (1.5x)" in v.reason


@pytest.mark.parametrize("t, level", [(0.0, Level.REFUSE), (0.09, Level.REFUSE), (0.1, Level.OK), (0.5, Level.OK),
                                      (0.51, Level.REFUSE), (60.0, Level.REFUSE)])
def test_offboard_loss_timeout_window(t, level):
    assert levels(with_(COM_OF_LOSS_T=t))["COM_OF_LOSS_T"] is level


def test_offboard_loss_window_is_the_config():
    cfg = config_with(CFG, preflight__offboard_loss_max_s=1.5)
    assert levels(with_(COM_OF_LOSS_T=1.0), cfg)["COM_OF_LOSS_T"] is Level.OK
    with pytest.raises(ConfigError, match="offboard_loss_min_s"):
        config_with(CFG, preflight__offboard_loss_min_s=0.6)


@pytest.mark.parametrize("act, rc, level", [
    (4, 4, Level.OK), (5, 4, Level.OK),
    (0, 4, Level.REFUSE), (1, 4, Level.REFUSE), (2, 4, Level.REFUSE),  # stick modes with the sticks disabled
    (0, 3, Level.WARN), (2, 0, Level.WARN),  # stick modes, a transmitter configured
    (3, 4, Level.WARN), (6, 4, Level.WARN), (7, 4, Level.WARN),
    (8, 4, Level.REFUSE), (-1, 4, Level.REFUSE), (4.5, 4, Level.REFUSE),
])
def test_offboard_loss_action(act, rc, level):
    assert levels(with_(COM_OBL_RC_ACT=act, COM_RC_IN_MODE=rc))["COM_OBL_RC_ACT"] is level


@pytest.mark.parametrize("mode, level", [(4, Level.OK)] + [(m, Level.WARN) for m in (0, 1, 2, 3, 5, 6, 7, 8)]
                         + [(9, Level.REFUSE), (-1, Level.REFUSE)])
def test_rc_input_mode(mode, level):
    assert levels(with_(COM_RC_IN_MODE=mode))["COM_RC_IN_MODE"] is level


@pytest.mark.parametrize("bits, level", [(11, Level.OK), (15, Level.OK), (3, Level.WARN), (7, Level.WARN),
                                         (0, Level.REFUSE), (1, Level.REFUSE), (2, Level.REFUSE), (9, Level.REFUSE),
                                         (14, Level.REFUSE), (16, Level.REFUSE), (-1, Level.REFUSE)])
def test_external_vision_bits(bits, level):
    assert levels(with_(EKF2_EV_CTRL=bits))["EKF2_EV_CTRL"] is level


@pytest.mark.parametrize("name", PARAMETERS)
def test_a_missing_or_non_finite_parameter_refuses_and_is_not_guessed(name):
    params = dict(GOOD)
    del params[name]
    v = {x.name: x for x in check_parameters(params, CFG)}[name]
    assert v.level is Level.REFUSE and v.value is None and "did not report" in v.reason
    assert refusal(check_parameters(params, CFG)) == f"refusing to arm: the vehicle did not report {name}, so the " \
                                                     f"flight cannot be checked."
    for bad in (float("nan"), float("inf"), "4", True):
        assert levels(with_(**{name: bad}))[name] is Level.REFUSE


def test_table_puts_each_value_beside_the_config_limit():
    text = table(check_parameters(with_(MC_ROLLRATE_MAX=220.0, COM_RC_IN_MODE=3), CFG))
    lines = text.splitlines()
    assert len(lines) == 1 + len(PARAMETERS)
    roll = next(line for line in lines if "MC_ROLLRATE_MAX" in line)
    assert "220 deg/s (3.84 rad/s)" in roll and ">= 8 rad/s (458 deg/s" in roll and "REFUSE" in roll
    assert "3 (RC or MAVLink, first)" in text and "4 (Land)" in text and "11 (hpos + vpos + yaw)" in text
