"""PX4 parameter checks at preflight (pure)."""

from __future__ import annotations

from swarmctl.preflight import FAILSAFE_PARAMS, param_mismatches, same_param_value, unlisted_failsafe_params


def test_float32_storage_is_not_a_mismatch():
    assert same_param_value(0.01, 0.009999999776482582)  # 0.01 as a float32
    assert not same_param_value(0.5, 1.0)


def test_every_differing_or_unreadable_parameter_is_named_with_its_meaning():
    out = param_mismatches({"COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 4, "EKF2_HGT_REF": 3},
                           {"COM_OF_LOSS_T": 1.0, "EKF2_HGT_REF": 3})
    assert out == ["PX4 parameter COM_OF_LOSS_T is 1, the config requires 0.5 (offboard setpoint timeout [s])",
                   "PX4 parameter COM_OBL_RC_ACT could not be read (the config requires 4)"]
    assert param_mismatches({"COM_OF_LOSS_T": 0.5}, {"COM_OF_LOSS_T": 0.5}) == []


def test_failsafe_parameters_the_config_leaves_out_are_reported():
    assert unlisted_failsafe_params({}) == list(FAILSAFE_PARAMS)
    assert "COM_OBL_RC_ACT" not in unlisted_failsafe_params({"COM_OBL_RC_ACT": 4})
