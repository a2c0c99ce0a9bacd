"""PX4 parameters the mock vehicle exposes and obeys, plus their MAVLink wire encoding.

Names, types and defaults follow PX4 v1.14–v1.16. Only parameters that change the mock's
behaviour (or that clients commonly read) are present; an unknown name is simply not found,
which is what PX4 answers too (no PARAM_VALUE, the client times out).

Wire encoding: PX4 declares ``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE`` and sends
INT32 values by copying the four bytes of the integer into the ``float param_value`` field.
MAVSDK 4 decodes PARAM_VALUE bytewise for every autopilot except ArduPilot, so a mock that
says ``MAV_AUTOPILOT_PX4`` in its HEARTBEAT must encode bytewise as well: a C-style cast would
make ``get_param_int`` return garbage (e.g. 1 becomes 1065353216).
Limitation: pymavlink carries ``param_value`` as a Python float, so an int32 whose bytes
are a float32 *signalling* NaN (|value| around 4.2e6..8.4e6 negative, or > 2.139e9) gets
quieted on the way and does not round-trip. No PX4 parameter takes such values.

Enumerations (as documented by PX4):

``COM_OBL_RC_ACT`` (action when offboard is lost)
    0 Position mode, 1 Altitude mode, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate,
    7 Disarm. The mock has no RC, so the manual modes 0/1/2 cannot run; like PX4's failsafe
    mode fallback it then holds (AUTO.LOITER). See :mod:`swarmctl.sim.px4_modes`.
``COM_LOW_BAT_ACT`` (battery failsafe)
    0 Warning only, 2 Land at critical, 3 Return at critical and land at emergency.
    (Value 1, "Return", was removed in PX4 v1.13; the mock treats it like 3.)
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

PARAM_TYPE_INT32 = mavlink.MAV_PARAM_TYPE_INT32
PARAM_TYPE_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32

_INT32 = struct.Struct("<i")
_FLOAT = struct.Struct("<f")


@dataclass(frozen=True)
class ParamSpec:
    """Definition of one PX4 parameter.

    Attributes
    ----------
    name : str
        PX4 name, at most 16 characters.
    param_type : int
        ``MAV_PARAM_TYPE_INT32`` or ``MAV_PARAM_TYPE_REAL32``.
    default : float or int
        PX4 default value (in the parameter's own unit).
    description : str
        One line: meaning and unit.
    min_value, max_value : float
        Accepted range; a PARAM_SET outside it is clamped like PX4's QGC metadata suggests
        (PX4 itself stores any value; clamping keeps the mock's physics sane).
    """

    name: str
    param_type: int
    default: float | int
    description: str
    min_value: float = -math.inf
    max_value: float = math.inf

    @property
    def is_int(self) -> bool:
        """True for INT32 parameters."""
        return self.param_type == PARAM_TYPE_INT32


#: The PX4 parameters the mock knows, in index order (PARAM_VALUE.param_index).
PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_OF_LOSS_T", PARAM_TYPE_REAL32, 1.0,
              "Offboard setpoint timeout before the failsafe [s]", 0.0, 60.0),
    ParamSpec("COM_OBL_RC_ACT", PARAM_TYPE_INT32, 0,
              "Offboard-loss action: 0 Pos,1 Alt,2 Manual,3 RTL,4 Land,5 Hold,6 Term,7 Disarm",
              0, 7),
    ParamSpec("COM_DISARM_LAND", PARAM_TYPE_REAL32, 2.0,
              "Auto-disarm delay after landing [s]; <= 0 disables", -1.0, 20.0),
    ParamSpec("COM_DISARM_PRFLT", PARAM_TYPE_REAL32, 10.0,
              "Auto-disarm delay when armed but never took off [s]; <= 0 disables", -1.0, 60.0),
    ParamSpec("COM_LOW_BAT_ACT", PARAM_TYPE_INT32, 0,
              "Battery failsafe: 0 Warning, 2 Land, 3 Return at critical / Land at emergency",
              0, 3),
    ParamSpec("BAT_LOW_THR", PARAM_TYPE_REAL32, 0.15, "Low battery threshold [0..1]", 0.12, 0.5),
    ParamSpec("BAT_CRIT_THR", PARAM_TYPE_REAL32, 0.07,
              "Critical battery threshold [0..1]", 0.05, 0.5),
    ParamSpec("BAT_EMERGEN_THR", PARAM_TYPE_REAL32, 0.05,
              "Emergency battery threshold [0..1]", 0.03, 0.5),
    ParamSpec("BAT1_N_CELLS", PARAM_TYPE_INT32, 3, "Cells in series (read-only in the mock)"),
    ParamSpec("MPC_THR_HOVER", PARAM_TYPE_REAL32, 0.5,
              "Hover thrust [0..1]; a nominal value (the vehicle's truth), not its true hover", 0.1, 0.8),
    ParamSpec("MPC_LAND_SPEED", PARAM_TYPE_REAL32, 0.7, "Land descent speed [m/s]", 0.6, 3.0),
    ParamSpec("MPC_TKO_SPEED", PARAM_TYPE_REAL32, 1.5, "Takeoff climb speed [m/s]", 1.0, 5.0),
    ParamSpec("MPC_XY_VEL_MAX", PARAM_TYPE_REAL32, 12.0, "Max horizontal speed [m/s]", 0.0, 20.0),
    ParamSpec("MPC_Z_VEL_MAX_UP", PARAM_TYPE_REAL32, 3.0, "Max ascent speed [m/s]", 0.5, 8.0),
    ParamSpec("MPC_Z_VEL_MAX_DN", PARAM_TYPE_REAL32, 1.5, "Max descent speed [m/s]", 0.5, 4.0),
    ParamSpec("MPC_TILTMAX_AIR", PARAM_TYPE_REAL32, 45.0, "Max tilt in air [deg]", 20.0, 89.0),
    ParamSpec("MIS_TAKEOFF_ALT", PARAM_TYPE_REAL32, 2.5, "Takeoff altitude [m]", 0.0, 80.0),
    ParamSpec("RTL_RETURN_ALT", PARAM_TYPE_REAL32, 60.0, "Return altitude [m] (above home)",
              0.0, 150.0),
    ParamSpec("NAV_RCL_ACT", PARAM_TYPE_INT32, 2, "RC-loss action (unused: the mock has no RC)"),
    ParamSpec("COM_RC_IN_MODE", PARAM_TYPE_INT32, 3,
              "RC input mode (unused: the mock has no RC; 3 = RC or MAVLink, keep first)"),
    ParamSpec("COM_ARM_WO_GPS", PARAM_TYPE_INT32, 1, "Allow arming without GPS (1)"),
    ParamSpec("EKF2_EV_CTRL", PARAM_TYPE_INT32, 15,
              "Vision fusion bitmask: 1 horiz pos, 2 vert pos, 4 vel, 8 yaw (mock: any mocap "
              "message is fused whatever the value)"),
    ParamSpec("EKF2_HGT_REF", PARAM_TYPE_INT32, 1, "Height reference: 0 baro,1 GPS,2 range,3 vision"),
    ParamSpec("MAV_SYS_ID", PARAM_TYPE_INT32, 1, "MAVLink system id (read-only in the mock)"),
)

_SPECS_BY_NAME: dict[str, ParamSpec] = {spec.name: spec for spec in PX4_PARAMS}
_READ_ONLY = frozenset({"BAT1_N_CELLS", "MAV_SYS_ID"})


def encode_param_value(value: float | int, param_type: int) -> float:
    """Value for the ``float param_value`` field, PX4 bytewise style.

    Parameters
    ----------
    value : float or int
        The parameter value.
    param_type : int
        ``MAV_PARAM_TYPE_*``.

    Returns
    -------
    float
        For INT32, the float whose four bytes are the little-endian int32; else ``value``.
    """
    if param_type == PARAM_TYPE_INT32:
        return _FLOAT.unpack(_INT32.pack(int(value)))[0]
    return float(value)


def decode_param_value(raw: float, param_type: int) -> float | int:
    """Inverse of :func:`encode_param_value` (decodes a PARAM_SET's ``param_value``)."""
    if param_type == PARAM_TYPE_INT32:
        return _INT32.unpack(_FLOAT.pack(raw))[0]
    return float(raw)


class ParamStore(Mapping[str, float | int]):
    """The vehicle's current parameter values, indexed like PX4's parameter list.

    Parameters
    ----------
    overrides : mapping of str to number, optional
        Initial values that replace PX4 defaults (e.g. ``{"COM_OF_LOSS_T": 0.5}``).
        Unknown names raise ``KeyError`` so a typo in a config does not pass silently.

    Notes
    -----
    Reads are plain dictionary lookups (the flight logic reads them every tick).
    """

    def __init__(self, overrides: Mapping[str, float | int] | None = None) -> None:
        self._values: dict[str, float | int] = {s.name: s.default for s in PX4_PARAMS}
        self._names: tuple[str, ...] = tuple(s.name for s in PX4_PARAMS)
        for name, value in (overrides or {}).items():
            self.force(name, value)

    def __getitem__(self, name: str) -> float | int:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    @staticmethod
    def spec(name: str) -> ParamSpec:
        """The :class:`ParamSpec` of ``name`` (``KeyError`` if unknown)."""
        return _SPECS_BY_NAME[name]

    def index(self, name: str) -> int:
        """Position of ``name`` in the list (PARAM_VALUE.param_index)."""
        return self._names.index(name)

    def name_at(self, index: int) -> str | None:
        """Name at ``index`` or None when out of range."""
        if 0 <= index < len(self._names):
            return self._names[index]
        return None

    def force(self, name: str, value: float | int) -> float | int:
        """Set a value without read-only checks (configuration time); returns the stored value."""
        spec = _SPECS_BY_NAME[name]
        if spec.is_int:
            stored: float | int = int(min(max(int(value), spec.min_value), spec.max_value))
        else:
            v = float(value)
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {value!r}")
            stored = min(max(v, spec.min_value), spec.max_value)
        self._values[name] = stored
        return stored

    def set_from_mavlink(self, name: str, raw: float, param_type: int) -> float | int | None:
        """Apply a PARAM_SET.

        Parameters
        ----------
        name : str
            Parameter name.
        raw : float
            The ``param_value`` field as received.
        param_type : int
            The ``param_type`` field. It must match the stored type (INT32 vs REAL32): a
            REAL32 value decoded as INT32 bytes would be garbage, so a mismatch is refused.

        Returns
        -------
        float or int or None
            The stored value, or None when the name is unknown, the type does not match or
            the value is unusable (non-finite float). Read-only parameters keep their value
            (returned unchanged).
        """
        spec = _SPECS_BY_NAME.get(name)
        if spec is None or param_type != spec.param_type:
            return None
        value = decode_param_value(raw, spec.param_type)
        if name in _READ_ONLY:
            return self._values[name]
        if not spec.is_int and not math.isfinite(value):
            return None
        return self.force(name, value)
