"""Preflight rules: parameters in, verdicts out (gcs/mission/preflight.py)."""

from __future__ import annotations

import math
import struct

import pytest

from gcs.config import ConfigError, config_with, default_config
from gcs.mission.preflight import (ARDUPILOT_RULES, PARAMETERS, PX4_RULES, Level, check_parameters, fixes, refusal,
                                   rules_for, table)

def float32(x: float) -> float:
    """x as the vehicle reports it: a 32-bit float."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


CFG = default_config()  # body_rate_max_radps 8.0, offboard loss 0.1 .. 0.1 s

GOOD = {"COM_OF_LOSS_T": 0.1, "COM_OBL_RC_ACT": 4, "COM_RC_IN_MODE": 4, "EKF2_EV_CTRL": 11}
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
                  "EKF2_EV_CTRL": Level.REFUSE}
    sentence = refusal(verdicts)
    assert sentence.startswith("refusing to arm: COM_OF_LOSS_T is 1 s") and sentence.endswith("above).")
    assert "and 1 more problem above" in sentence and ". " not in sentence and "\n" not in sentence  # one sentence


def test_px4_rate_limits_are_not_read_they_limit_no_offboard_setpoint():
    """MC_ROLLRATE_MAX / MC_PITCHRATE_MAX clamp PX4's attitude loop, not an offboard body-rate setpoint
    (MulticopterRateControl::Run takes it as it comes): no rule, so the table neither reads nor judges them."""
    assert not {"MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX", "MC_ACRO_R_MAX"} & set(PARAMETERS)
    assert refusal(check_parameters(with_(MC_ROLLRATE_MAX=1.0, MC_PITCHRATE_MAX=1.0), CFG)) is None
    assert rules_for("px4") is PX4_RULES and rules_for("ardupilot") is ARDUPILOT_RULES
    with pytest.raises(ValueError, match="no preflight rules"):
        rules_for("betaflight")


@pytest.mark.parametrize("t, level", [(0.0, Level.REFUSE), (0.09, Level.REFUSE), (0.1, Level.OK),
                                      (float32(0.1), Level.OK), (0.11, Level.REFUSE), (0.5, Level.REFUSE),
                                      (60.0, Level.REFUSE)])
def test_offboard_loss_timeout_window(t, level):
    """0.1 s, as the vehicle reports it (a 32-bit float, 0.10000000149 s), is inside the 0.1 .. 0.1 s window."""
    assert levels(with_(COM_OF_LOSS_T=t))["COM_OF_LOSS_T"] is level


def test_a_timeout_above_the_measured_bound_is_refused_with_its_risk_and_how_to_allow_it():
    v = {x.name: x for x in check_parameters(with_(COM_OF_LOSS_T=0.5), CFG)}["COM_OF_LOSS_T"]
    assert v.level is Level.REFUSE
    assert "hard touch-downs" in v.reason and "departures" in v.reason and "docs/failsafe_timeouts.md" in v.reason
    assert "set COM_OF_LOSS_T to 0.1 s or less" in v.reason and "raising preflight.offboard_loss_max_s" in v.reason


@pytest.mark.parametrize("t, level", [(0.1, Level.OK), (0.3, Level.WARN), (1.0, Level.WARN), (1.6, Level.REFUSE)])
def test_a_longer_timeout_the_config_allows_is_flown_with_a_warning_that_names_the_risk(t, level):
    """The config may allow what the fault campaign found unsafe; the preflight then warns, and says why."""
    cfg = config_with(CFG, preflight__offboard_loss_max_s=1.5)
    v = {x.name: x for x in check_parameters(with_(COM_OF_LOSS_T=t), cfg)}["COM_OF_LOSS_T"]
    assert v.level is level
    assert (refusal(check_parameters(with_(COM_OF_LOSS_T=t), cfg)) is None) == (level is not Level.REFUSE)
    if level is Level.WARN:
        assert f"{t:g} s, allowed by preflight.offboard_loss_max_s = 1.5 s but longer than the 0.1 s measured" \
            in v.reason
        assert "flies the last body-rate setpoint that long" in v.reason and "hard touch-downs" in v.reason


def test_offboard_loss_window_is_the_config():
    cfg = config_with(CFG, preflight__offboard_loss_max_s=1.5)
    assert levels(with_(COM_OF_LOSS_T=1.5), cfg)["COM_OF_LOSS_T"] is Level.WARN
    assert levels(with_(COM_OF_LOSS_T=0.09), config_with(CFG, preflight__offboard_loss_min_s=0.05))["COM_OF_LOSS_T"] \
        is Level.OK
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
    text = table(check_parameters(with_(COM_OF_LOSS_T=0.8, COM_RC_IN_MODE=3), CFG))
    lines = text.splitlines()
    assert len(lines) == 1 + len(PARAMETERS)
    loss = next(line for line in lines if "COM_OF_LOSS_T" in line)
    assert "0.8 s" in loss and "0.1 .. 0.1 s (preflight.offboard_loss_*)" in loss and "REFUSE" in loss
    assert "3 (RC or MAVLink, first)" in text and "4 (Land)" in text and "11 (hpos + vpos + yaw)" in text


# --------------------------------------------------------------------------- ArduPilot Copter

AP_GOOD = {"GUID_OPTIONS": 8, "GUID_TIMEOUT": 0.1, "FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 1.5, "SYSID_MYGCS": 255,
           "ATC_ANGLE_BOOST": 0, "ATC_RATE_FF_ENAB": 1, "ATC_ACCEL_R_MAX": 0.0, "ATC_ACCEL_P_MAX": 0.0,
           "SCR_ENABLE": 1, "GLS_ENABLE": 1.0, "GLS_TIMEOUT": 0.1, "WPNAV_ACCEL_Z": 500.0}
AP_DEFAULTS = {"GUID_OPTIONS": 0, "GUID_TIMEOUT": 3.0, "FS_GCS_ENABLE": 0, "FS_GCS_TIMEOUT": 5.0, "SYSID_MYGCS": 255,
               "ATC_ANGLE_BOOST": 1, "ATC_RATE_FF_ENAB": 1, "ATC_ACCEL_R_MAX": 110000.0, "ATC_ACCEL_P_MAX": 110000.0,
               "SCR_ENABLE": 0, "WPNAV_ACCEL_Z": 100.0}
LINK_STOP_PARAMS = ("SCR_ENABLE", "GLS_ENABLE", "GLS_TIMEOUT", "WPNAV_ACCEL_Z")
"""Absent, they warn (the link stop script and the climb's stop: tests/test_ardupilot_link_stop.py)."""
"""A fresh Copter: GUID_OPTIONS 0, GUID_TIMEOUT 3 s, FS_GCS_ENABLE 0, FS_GCS_TIMEOUT 5 s (ArduCopter/Parameters.cpp),
SYSID_MYGCS 255, ATC_ANGLE_BOOST 1 (AC_AttitudeControl.cpp); the acceleration limits are the medium setting of their
value lists."""
AP_CFG = config_with(CFG, mavlink__heartbeat_period_s=0.25)
"""The config docs/ardupilot.md sets up: our heartbeat at 4 Hz, so that FS_GCS_TIMEOUT may be 1.5 s."""


def ap(params, cfg=AP_CFG):
    return {v.name: v for v in check_parameters(params, cfg, ARDUPILOT_RULES)}


def ap_with(**kw):
    return {**AP_GOOD, **kw}


def test_an_ardupilot_copter_set_up_as_docs_ardupilot_says_may_fly():
    verdicts = check_parameters(AP_GOOD, AP_CFG, ARDUPILOT_RULES)
    assert [v.name for v in verdicts] == ["GUID_OPTIONS", "GUID_TIMEOUT", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "SYSID_MYGCS",
                                          "ATC_ANGLE_BOOST", "ATC_RATE_FF_ENAB", "ATC_ACCEL_R_MAX", "ATC_ACCEL_P_MAX",
                                          *LINK_STOP_PARAMS]
    assert all(v.level is Level.OK for v in verdicts) and refusal(verdicts) is None and not fixes(verdicts)


def test_ardupilot_defaults_are_refused_and_three_of_them_have_a_fix():
    verdicts = check_parameters(AP_DEFAULTS, CFG, ARDUPILOT_RULES)
    assert {v.name: v.level for v in verdicts} == {
        "GUID_OPTIONS": Level.REFUSE, "GUID_TIMEOUT": Level.REFUSE, "FS_GCS_ENABLE": Level.REFUSE,
        "FS_GCS_TIMEOUT": Level.WARN,
        "SYSID_MYGCS": Level.OK, "ATC_ANGLE_BOOST": Level.REFUSE, "ATC_RATE_FF_ENAB": Level.OK,
        "ATC_ACCEL_R_MAX": Level.WARN, "ATC_ACCEL_P_MAX": Level.WARN, **dict.fromkeys(LINK_STOP_PARAMS, Level.WARN)}
    assert {v.name: v.fix for v in fixes(verdicts)} == {"GUID_OPTIONS": 8, "ATC_ANGLE_BOOST": 0}
    sentence = refusal(verdicts)
    assert sentence.startswith("refusing to arm: GUID_OPTIONS is 0: bit 3 (8) is clear") and "climb-rate" in sentence
    assert "set GUID_OPTIONS to 8" in sentence and "and 3 more problems above" in sentence


@pytest.mark.parametrize("value, level, fix", [(8, Level.OK, None), (9, Level.OK, None), (255, Level.OK, None),
                                               (0, Level.REFUSE, 8), (7, Level.REFUSE, 15), (-1, Level.REFUSE, None),
                                               (8.5, Level.REFUSE, None)])
def test_guid_options_bit_3_makes_the_thrust_field_throttle(value, level, fix):
    v = ap(ap_with(GUID_OPTIONS=value))["GUID_OPTIONS"]
    assert (v.level, v.fix) == (level, fix)


@pytest.mark.parametrize("t, level", [(0.0, Level.OK), (0.05, Level.OK), (0.1, Level.OK), (float32(0.1), Level.OK),
                                      (0.2, Level.REFUSE), (0.5, Level.REFUSE), (3.0, Level.REFUSE)])
def test_guid_timeout_is_taken_as_at_least_0_1_s_and_held_to_the_window(t, level):
    v = ap(ap_with(GUID_TIMEOUT=t))["GUID_TIMEOUT"]
    assert v.level is level
    assert ("taken as 0.1 s" in v.shown) == (t < 0.1)
    cfg = config_with(AP_CFG, preflight__offboard_loss_max_s=0.5, preflight__offboard_loss_min_s=0.2)
    assert ap(ap_with(GUID_TIMEOUT=t), cfg)["GUID_TIMEOUT"].level is (
        Level.WARN if 0.2 <= t <= 0.5 else Level.REFUSE)  # allowed by the config, above the 0.1 s measured
    if level is Level.REFUSE:
        assert "ArduPilot flies the last body-rate setpoint" in v.reason and "hard touch-downs" in v.reason


@pytest.mark.parametrize("action, level", [(5, Level.OK), (7, Level.WARN), (1, Level.WARN), (3, Level.WARN),
                                           (4, Level.WARN), (6, Level.WARN), (2, Level.WARN), (0, Level.REFUSE),
                                           (8, Level.REFUSE), (-1, Level.REFUSE)])
def test_fs_gcs_enable(action, level):
    v = ap(ap_with(FS_GCS_ENABLE=action))["FS_GCS_ENABLE"]
    assert v.level is level
    if action == 0:
        assert "nothing to land it" in v.reason and "set FS_GCS_ENABLE to 5" in v.reason
    if action == 7:
        assert "hovers in BRAKE" in v.reason and "set FS_GCS_ENABLE to 5" in v.reason
    elif level is Level.WARN:
        assert "RTL_ALT" in v.reason


@pytest.mark.parametrize("t, period, level", [
    (1.5, 0.25, Level.OK), (float32(1.5), 0.25, Level.OK), (0.75, 0.25, Level.OK), (0.3, 0.1, Level.OK),
    (float32(0.3), 0.1, Level.OK), (0.29, 0.1, Level.REFUSE), (0.7, 0.25, Level.REFUSE), (0.0, 0.1, Level.REFUSE),
    (1.6, 0.25, Level.WARN), (5.0, 0.25, Level.WARN), (5.0, 1.0, Level.WARN), (3.0, 1.0, Level.WARN),
    (2.0, 1.0, Level.REFUSE), (1.5, 1.0, Level.REFUSE)])
def test_fs_gcs_timeout_spans_three_heartbeats_and_warns_of_the_drift_above_the_measured_bound(t, period, level):
    v = ap(ap_with(FS_GCS_TIMEOUT=t), config_with(CFG, mavlink__heartbeat_period_s=period))["FS_GCS_TIMEOUT"]
    assert v.level is level
    if level is Level.REFUSE:
        assert "late ones would land the vehicle" in v.reason and f"heartbeat_period_s = {period:g} s" in v.reason
    if level is Level.WARN:
        assert "does not stop it" in v.reason and "drifts" in v.reason and "out of the flight volume" in v.reason
        assert "Set FS_GCS_TIMEOUT to 1.5 s" in v.reason and "heartbeat_period_s to 0.5 s or less" in v.reason
        assert "10.8 m" in v.reason


@pytest.mark.parametrize("name", ["SYSID_MYGCS", "MAV_GCS_SYSID"])
def test_the_gcs_failsafe_must_watch_our_system_id_under_either_name(name):
    base = {k: v for k, v in AP_GOOD.items() if k != "SYSID_MYGCS"}
    assert ap({**base, name: 255})[name].level is Level.OK
    v = ap({**base, name: 254})[name]
    assert v.level is Level.REFUSE and v.fix == 255 and "we are system 255" in v.reason
    cfg = config_with(CFG, mavlink__source_system=254)
    assert ap({**base, name: 254}, cfg)[name].level is Level.OK
    missing = {x.name: x for x in check_parameters(base, CFG, ARDUPILOT_RULES)}["SYSID_MYGCS / MAV_GCS_SYSID"]
    assert missing.level is Level.REFUSE and "did not report SYSID_MYGCS / MAV_GCS_SYSID" in missing.reason
    assert ("SYSID_MYGCS", "MAV_GCS_SYSID") in ARDUPILOT_RULES.alternatives
    assert {"SYSID_MYGCS", "MAV_GCS_SYSID"} <= set(ARDUPILOT_RULES.parameters)


@pytest.mark.parametrize("value, level", [(0, Level.OK), (1, Level.REFUSE), (2, Level.REFUSE)])
def test_angle_boost_is_refused_because_our_thrust_is_already_along_the_tilted_axis(value, level):
    v = ap(ap_with(ATC_ANGLE_BOOST=value))["ATC_ANGLE_BOOST"]
    assert v.level is level
    if value == 1:
        assert v.fix == 0 and "cosine of the tilt" in v.reason


@pytest.mark.parametrize("value, level", [(1, Level.OK), (0, Level.REFUSE), (3, Level.REFUSE)])
def test_rate_feedforward_must_be_on(value, level):
    assert ap(ap_with(ATC_RATE_FF_ENAB=value))["ATC_RATE_FF_ENAB"].level is level


def test_the_rate_acceleration_limit_warns_with_the_time_to_the_planning_rate():
    # 110000 cdeg/s^2 = 1100 deg/s^2 = 19.2 rad/s^2: 8 rad/s takes 0.42 s
    v = ap(ap_with(ATC_ACCEL_R_MAX=110000.0))["ATC_ACCEL_R_MAX"]
    assert v.level is Level.WARN and "roll-rate commands at 1100 deg/s^2" in v.reason and "0.42 s" in v.reason
    v = ap(ap_with(ATC_ACCEL_P_MAX=180000.0), config_with(CFG, vehicle__body_rate_max_radps=4.0))["ATC_ACCEL_P_MAX"]
    assert v.level is Level.WARN and "pitch-rate" in v.reason and f"{4.0 / math.radians(1800.0):.2f} s" in v.reason
    assert ap(ap_with(ATC_ACCEL_P_MAX=-1.0))["ATC_ACCEL_P_MAX"].level is Level.REFUSE
    # 0: no limit before 4.7 (SYSID_MYGCS reported), 1800 deg/s^2 in 4.7 (MAV_GCS_SYSID reported)
    assert ap(AP_GOOD)["ATC_ACCEL_R_MAX"].level is Level.OK
    v47 = ap({**{k: v for k, v in AP_GOOD.items() if k != "SYSID_MYGCS"}, "MAV_GCS_SYSID": 255})["ATC_ACCEL_R_MAX"]
    assert v47.level is Level.WARN and "1800 deg/s^2" in v47.reason and "0.25 s" in v47.reason


@pytest.mark.parametrize("name", ARDUPILOT_RULES.parameters)
def test_an_unreported_or_non_finite_ardupilot_parameter_refuses(name):
    if name in ("SYSID_MYGCS", "MAV_GCS_SYSID"):
        return  # one of the two names is enough: test_the_gcs_failsafe_must_watch_our_system_id_under_either_name
    params = {k: v for k, v in AP_GOOD.items() if k != name}
    absent = Level.WARN if name in LINK_STOP_PARAMS else Level.REFUSE
    assert ap(params)[name].level is absent and ap(params)[name].value is None
    for bad in (float("nan"), "8", True):
        assert ap(ap_with(**{name: bad}))[name].level is Level.REFUSE
