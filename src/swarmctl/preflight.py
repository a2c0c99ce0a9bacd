"""Preflight checks of a vehicle's PX4 parameters (pure).

A flight is only as safe as the failsafes PX4 applies when swarmctl cannot act: an agent that
crashes stops its setpoint stream, and PX4 then does what ``COM_OBL_RC_ACT`` says after
``COM_OF_LOSS_T``. The swarm config lists the parameters its vehicles must have
(``px4_params``); the agent sets them at preflight while disarmed (or only verifies them,
``px4_param_policy: verify``), reads every one back, and refuses to arm, naming the parameter,
when one differs (:func:`param_mismatches`). The failsafe-relevant parameters the config does
not list are read and logged (:data:`FAILSAFE_PARAMS`), and ``swarmctl check`` warns about them
for real and SITL vehicles.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

__all__ = ["FAILSAFE_PARAMS", "param_mismatches", "same_param_value", "unlisted_failsafe_params"]

#: PX4 parameters that decide what a vehicle does when swarmctl cannot act, and what they mean.
FAILSAFE_PARAMS: dict[str, str] = {
    "COM_OF_LOSS_T": "offboard setpoint timeout [s]",
    "COM_OBL_RC_ACT": "action when offboard is lost (4 Land, 5 Hold; 0-2 need RC)",
    "NAV_RCL_ACT": "RC-loss action (0 disabled, 1 Hold, 2 Return, 3 Land)",
    "COM_RC_IN_MODE": "RC input mode (4: no RC at all)",
    "COM_LOW_BAT_ACT": "battery failsafe (0 warn, 2 land at critical, 3 return at critical / land at emergency)",
}


def same_param_value(a: float, b: float) -> bool:
    """Equal as PX4 stores them (FLOAT parameters are float32: relative tolerance 1e-6)."""
    return math.isclose(float(a), float(b), rel_tol=1e-6, abs_tol=1e-9)


def param_mismatches(required: Mapping[str, float], actual: Mapping[str, float]) -> list[str]:
    """One line per required parameter the vehicle does not have, or has with another value.

    Parameters
    ----------
    required : mapping of str to float
        The config's ``px4_params``.
    actual : mapping of str to float
        Values read back from the vehicle (a missing name = could not be read).
    """
    out = []
    for name, want in required.items():
        if name not in actual:
            out.append(f"PX4 parameter {name} could not be read (the config requires {want:g})")
        elif not same_param_value(actual[name], want):
            what = FAILSAFE_PARAMS.get(name)
            out.append(f"PX4 parameter {name} is {actual[name]:g}, the config requires {want:g}"
                       + (f" ({what})" if what else ""))
    return out


def unlisted_failsafe_params(required: Mapping[str, float]) -> list[str]:
    """The failsafe-relevant parameters the config leaves to whatever the vehicle has."""
    return [name for name in FAILSAFE_PARAMS if name not in required]
