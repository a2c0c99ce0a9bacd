"""PX4-like flight logic of the mock vehicle: arming, modes, failsafes, auto-disarm.

This module is pure: no I/O, no asyncio, no MAVLink objects. Time is the vehicle's
simulated clock in seconds, passed into every call, so the logic can be driven and tested
step by step. The protocol layer (:mod:`swarmctl.sim.vehicle`) translates MAVLink into
these calls and the results back into COMMAND_ACK / HEARTBEAT / STATUSTEXT.

Rules (chosen to match PX4 v1.14–v1.16; where the mock simplifies, it says so)

Arming
    Accepted when already armed. Denied with a STATUSTEXT reason when: the system is not
    ready yet (``ready_after_s``, PX4 needs ~10 s for its estimator); the vehicle is not
    landed; the battery warning is CRITICAL or worse (PX4's battery check blocks arming from
    the critical level, ``remaining < BAT_CRIT_THR``; LOW only warns); the vehicle was
    terminated; or the mode is OFFBOARD without a fresh setpoint stream.
Disarming
    Denied in the air unless forced (MAV_CMD 400 param2 = 21196, which is what MAVSDK's
    ``kill()`` sends). A forced disarm cuts the motors wherever the vehicle is.
Modes
    OFFBOARD needs a setpoint received within ``COM_OF_LOSS_T``. MANUAL / ALTCTL / POSCTL
    need RC, which the mock does not have: denied. AUTO.TAKEOFF, AUTO.LOITER, AUTO.LAND and
    AUTO.RTL are always accepted. While a battery failsafe holds the vehicle in LAND, only
    LAND is accepted.
Offboard loss
    In OFFBOARD, armed, with no setpoint for longer than ``COM_OF_LOSS_T``: the action of
    ``COM_OBL_RC_ACT`` (0/1/2 → Hold because there is no RC, 3 RTL, 4 Land, 5 Hold,
    6 Terminate, 7 Disarm) and a STATUSTEXT.
Battery
    Warning levels from ``remaining`` against BAT_LOW_THR / BAT_CRIT_THR / BAT_EMERGEN_THR,
    latched (they never decrease). LOW: warning. CRITICAL: ``COM_LOW_BAT_ACT`` 0 warning,
    2 Land, 1/3 RTL. EMERGENCY: 0 warning, 1/2/3 Land. Actions happen only in the air.
Land detection and auto-disarm
    Landed after ``LAND_DETECT_S`` of continuous ground contact. Armed and landed after
    having flown for ``COM_DISARM_LAND`` → disarm; armed and never took off for
    ``COM_DISARM_PRFLT`` → disarm (values <= 0 disable either).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum, IntEnum

#: Continuous ground contact before the land detector says "landed" [s].
LAND_DETECT_S = 0.5

# MAVLink constants (copied as plain ints so that this module needs no pymavlink).
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

MAV_STATE_BOOT = 1
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
MAV_STATE_EMERGENCY = 6

SEVERITY_EMERGENCY = 0
SEVERITY_CRITICAL = 2
SEVERITY_WARNING = 4
SEVERITY_NOTICE = 5
SEVERITY_INFO = 6


class FlightMode(Enum):
    """PX4 flight modes the mock can report, value = (main mode, sub mode)."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode: ``main << 16 | sub << 24``."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> FlightMode | None:
        """Mode for a PX4 (main, sub) pair; sub 0 of AUTO means LOITER; None if unknown."""
        if main == 4 and sub == 0:
            sub = 3
        for mode in cls:
            if mode.value == (main, sub):
                return mode
        return None


class LandedState(IntEnum):
    """MAV_LANDED_STATE values for EXTENDED_SYS_STATE."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class BatteryWarning(IntEnum):
    """PX4 battery warning level (MAV_BATTERY_CHARGE_STATE = level + 1)."""

    NONE = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


class RtlPhase(IntEnum):
    """Phases of the mock's AUTO.RTL."""

    CLIMB = 0
    RETURN = 1
    LAND = 2


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT the vehicle should send.

    Attributes
    ----------
    severity : int
        MAV_SEVERITY (0 emergency … 7 debug).
    text : str
        Message, at most 50 characters on the wire (longer is truncated).
    """

    severity: int
    text: str


@dataclass(frozen=True)
class Outcome:
    """Result of a command.

    Attributes
    ----------
    result : int
        MAV_RESULT for the COMMAND_ACK.
    text : StatusText or None
        Reason sent as STATUSTEXT (denials only).
    """

    result: int
    text: StatusText | None = None

    @property
    def accepted(self) -> bool:
        """True for MAV_RESULT_ACCEPTED."""
        return self.result == MAV_RESULT_ACCEPTED


_OK = Outcome(MAV_RESULT_ACCEPTED)


def _denied(text: str, severity: int = SEVERITY_CRITICAL) -> Outcome:
    return Outcome(MAV_RESULT_DENIED, StatusText(severity, text))


class FlightLogic:
    """Arming state, flight mode and failsafes of one vehicle.

    Parameters
    ----------
    params : mapping of str to number
        Live PX4 parameters (a :class:`swarmctl.sim.px4_params.ParamStore`); read on every
        call, so a PARAM_SET takes effect immediately.
    ready_after_s : float
        Simulated time before arming is allowed [s] (PX4 SITL: about 10 s).

    Attributes
    ----------
    armed : bool
        Motors armed.
    mode : FlightMode
        Current flight mode (PX4 boots in AUTO.LOITER when it has no RC).
    landed : bool
        Output of the land detector.
    took_off : bool
        The vehicle has been in the air since it was armed.
    battery_warning : BatteryWarning
        Latched warning level.
    terminated : bool
        Flight termination happened (``COM_OBL_RC_ACT`` = 6); arming is impossible after it.
    failsafe : str or None
        Name of the active failsafe (``"offboard_loss"``, ``"battery"``) or None.
    mode_epoch : int
        Incremented on every mode change or arming; the guidance layer re-captures its hold
        point when it changes.
    rtl_phase : RtlPhase
        Phase of AUTO.RTL.
    last_setpoint_s : float
        Simulated time of the last offboard setpoint [s] (-inf before the first).
    events : list of (float, str)
        Log of state changes (time [s], description), for tests and diagnostics.
    """

    def __init__(self, params: Mapping[str, float | int], ready_after_s: float = 1.0) -> None:
        self.params = params
        self.ready_after_s = float(ready_after_s)
        self.armed = False
        self.mode = FlightMode.AUTO_LOITER
        self.landed = True
        self.took_off = False
        self.battery_warning = BatteryWarning.NONE
        self.terminated = False
        self.failsafe: str | None = None
        self.mode_epoch = 0
        self.rtl_phase = RtlPhase.CLIMB
        self.last_setpoint_s = -math.inf
        self.events: list[tuple[float, str]] = []
        self._armed_at_s = 0.0
        self._ground_since_s: float | None = 0.0
        self._landed_at_s = 0.0
        self._now_s = 0.0
        self._outbox: list[StatusText] = []

    # ------------------------------------------------------------------ queries
    def setpoint_fresh(self, t_s: float) -> bool:
        """True when an offboard setpoint arrived within ``COM_OF_LOSS_T``."""
        return t_s - self.last_setpoint_s <= float(self.params["COM_OF_LOSS_T"])

    @property
    def system_status(self) -> int:
        """HEARTBEAT.system_status (MAV_STATE)."""
        if self._now_s < self.ready_after_s:
            return MAV_STATE_BOOT
        if self.terminated or self.battery_warning >= BatteryWarning.EMERGENCY:
            return MAV_STATE_EMERGENCY
        if self.failsafe is not None or self.battery_warning >= BatteryWarning.CRITICAL:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    @property
    def landed_state(self) -> LandedState:
        """EXTENDED_SYS_STATE.landed_state."""
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode is FlightMode.AUTO_LAND or (
                self.mode is FlightMode.AUTO_RTL and self.rtl_phase is RtlPhase.LAND):
            return LandedState.LANDING
        if self.mode is FlightMode.AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        return LandedState.IN_AIR

    def pop_status_texts(self) -> list[StatusText]:
        """STATUSTEXTs produced since the last call (oldest first)."""
        out, self._outbox = self._outbox, []
        return out

    # ------------------------------------------------------------------ inputs
    def note_setpoint(self, t_s: float) -> None:
        """An offboard setpoint (attitude or position target) arrived at ``t_s``."""
        self.last_setpoint_s = t_s

    def arm(self, t_s: float) -> Outcome:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 1."""
        self._now_s = t_s
        if self.armed:
            return _OK
        if self.terminated:
            return _denied("Arming denied: flight terminated, reboot required")
        if t_s < self.ready_after_s:
            return _denied("Arming denied: system not ready")
        if not self.landed:
            return _denied("Arming denied: vehicle not landed")
        if self.battery_warning >= BatteryWarning.CRITICAL:
            return _denied("Arming denied: low battery")
        if self.mode is FlightMode.OFFBOARD and not self.setpoint_fresh(t_s):
            return _denied("Arming denied: no offboard signal")
        self.armed = True
        self.took_off = False
        self._armed_at_s = t_s
        self.mode_epoch += 1
        self._log(t_s, "armed")
        self._say(SEVERITY_INFO, "Armed by external command")
        return _OK

    def disarm(self, t_s: float, force: bool = False) -> Outcome:
        """MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (``force`` = param2 21196, MAVSDK kill)."""
        self._now_s = t_s
        if not self.armed:
            return _OK
        if not force and not self.landed:
            return _denied("Disarming denied: not landed")
        self._disarm(t_s, "killed" if force else "disarmed",
                     "Disarmed by kill" if force else "Disarmed by external command")
        return _OK

    def set_mode(self, t_s: float, mode: FlightMode) -> Outcome:
        """MAV_CMD_DO_SET_MODE (also used for NAV_LAND / NAV_TAKEOFF)."""
        self._now_s = t_s
        if mode is self.mode:
            return _OK
        if mode in (FlightMode.MANUAL, FlightMode.ALTCTL, FlightMode.POSCTL):
            return _denied(f"Switching to {mode.name} is not possible: no manual control")
        if self.failsafe == "battery" and self.armed and mode is not FlightMode.AUTO_LAND:
            return _denied("Mode change denied: battery failsafe active")
        if mode is FlightMode.OFFBOARD and not self.setpoint_fresh(t_s):
            return _denied("Switching to Offboard is not available: no setpoints")
        self.failsafe = None
        self._enter(t_s, mode, "commanded")
        return _OK

    def update(self, t_s: float, on_ground: bool, battery_remaining: float | None = None,
               altitude_m: float = 0.0, home_distance_m: float = 0.0) -> None:
        """Advance the logic to ``t_s`` (call at the physics rate or at least at 10 Hz).

        Parameters
        ----------
        t_s : float
            Simulated time [s].
        on_ground : bool
            The plant touches the ground.
        battery_remaining : float or None
            State of charge [0..1]; None = no battery model.
        altitude_m : float
            Height above home [m] (positive up).
        home_distance_m : float
            Horizontal distance to home [m].
        """
        self._now_s = t_s
        p = self.params
        self._detect_land(t_s, on_ground)
        if battery_remaining is not None:
            self._battery(t_s, battery_remaining)
        if (self.armed and self.mode is FlightMode.OFFBOARD
                and t_s - self.last_setpoint_s > float(p["COM_OF_LOSS_T"])):
            self._offboard_lost(t_s)
        if (self.armed and self.mode is FlightMode.AUTO_TAKEOFF and not self.landed
                and altitude_m >= float(p["MIS_TAKEOFF_ALT"]) - 0.1):
            self._enter(t_s, FlightMode.AUTO_LOITER, "takeoff complete")
        if self.armed and self.mode is FlightMode.AUTO_RTL:
            self._rtl(t_s, altitude_m, home_distance_m)
        if self.armed:
            self._auto_disarm(t_s)

    # ------------------------------------------------------------------ internals
    def _log(self, t_s: float, what: str) -> None:
        self.events.append((t_s, what))

    def _say(self, severity: int, text: str) -> None:
        self._outbox.append(StatusText(severity, text))

    def _enter(self, t_s: float, mode: FlightMode, why: str) -> None:
        self.mode = mode
        self.mode_epoch += 1
        if mode is FlightMode.AUTO_RTL:
            self.rtl_phase = RtlPhase.CLIMB
        self._log(t_s, f"mode {mode.name} ({why})")

    def _disarm(self, t_s: float, what: str, text: str) -> None:
        self.armed = False
        self.mode_epoch += 1
        self._log(t_s, what)
        self._say(SEVERITY_INFO, text)
        if self.failsafe == "offboard_loss":
            self.failsafe = None

    def _detect_land(self, t_s: float, on_ground: bool) -> None:
        if not on_ground:
            self._ground_since_s = None
            if self.landed:
                self.landed = False
                self.took_off = True
                self._log(t_s, "in air")
            return
        if self._ground_since_s is None:
            self._ground_since_s = t_s
        if not self.landed and (t_s - self._ground_since_s >= LAND_DETECT_S or not self.armed):
            self.landed = True
            self._landed_at_s = t_s
            self._log(t_s, "landed")
            self._say(SEVERITY_INFO, "Landing detected")

    def _fallback_hold(self, t_s: float, why: str) -> None:
        self._enter(t_s, FlightMode.AUTO_LOITER, why)

    def _offboard_lost(self, t_s: float) -> None:
        action = int(self.params["COM_OBL_RC_ACT"])
        self.failsafe = "offboard_loss"
        self._log(t_s, f"offboard lost (COM_OBL_RC_ACT={action})")
        if action == 3:
            self._say(SEVERITY_CRITICAL, "Failsafe: offboard lost, switching to Return")
            self._enter(t_s, FlightMode.AUTO_RTL, "offboard loss")
        elif action == 4:
            self._say(SEVERITY_CRITICAL, "Failsafe: offboard lost, switching to Land")
            self._enter(t_s, FlightMode.AUTO_LAND, "offboard loss")
        elif action in (6, 7):
            self._say(SEVERITY_EMERGENCY, "Failsafe: offboard lost, " +
                      ("terminating flight" if action == 6 else "disarming"))
            self._fallback_hold(t_s, "offboard loss")
            self.terminated = action == 6
            self._disarm(t_s, "killed", "Disarmed by failsafe")
        else:  # 0/1/2 need RC (the mock has none) → PX4 falls back to Hold; 5 is Hold
            self._say(SEVERITY_CRITICAL, "Failsafe: offboard lost, switching to Hold")
            self._fallback_hold(t_s, "offboard loss")

    def _battery(self, t_s: float, remaining: float) -> None:
        p = self.params
        if remaining < float(p["BAT_EMERGEN_THR"]):
            level = BatteryWarning.EMERGENCY
        elif remaining < float(p["BAT_CRIT_THR"]):
            level = BatteryWarning.CRITICAL
        elif remaining < float(p["BAT_LOW_THR"]):
            level = BatteryWarning.LOW
        else:
            level = BatteryWarning.NONE
        if level <= self.battery_warning:
            return
        self.battery_warning = level
        self._log(t_s, f"battery {level.name}")
        action = int(p["COM_LOW_BAT_ACT"])
        if level is BatteryWarning.LOW:
            self._say(SEVERITY_WARNING, "Low battery level! Return advised")
            return
        in_air = self.armed and not self.landed
        if level is BatteryWarning.CRITICAL:
            if action == 0 or not in_air:
                self._say(SEVERITY_CRITICAL, "Critical battery level! Land now")
                return
            target = FlightMode.AUTO_LAND if action == 2 else FlightMode.AUTO_RTL
        else:
            if action == 0 or not in_air:
                self._say(SEVERITY_EMERGENCY, "Emergency battery level! Land immediately")
                return
            target = FlightMode.AUTO_LAND
        self._say(SEVERITY_CRITICAL if level is BatteryWarning.CRITICAL else SEVERITY_EMERGENCY,
                  f"Failsafe: {level.name.lower()} battery, switching to "
                  f"{'Land' if target is FlightMode.AUTO_LAND else 'Return'}")
        self.failsafe = "battery" if target is FlightMode.AUTO_LAND else self.failsafe
        if self.mode is not target:
            self._enter(t_s, target, f"battery {level.name}")

    def _rtl(self, t_s: float, altitude_m: float, home_distance_m: float) -> None:
        target_alt = float(self.params["RTL_RETURN_ALT"])
        if self.rtl_phase is RtlPhase.CLIMB and altitude_m >= target_alt - 0.3:
            self.rtl_phase = RtlPhase.RETURN
            self._log(t_s, "rtl return")
        if self.rtl_phase is RtlPhase.RETURN and home_distance_m < 0.5:
            self.rtl_phase = RtlPhase.LAND
            self._log(t_s, "rtl land")

    def _auto_disarm(self, t_s: float) -> None:
        p = self.params
        if self.landed and self.took_off:
            delay = float(p["COM_DISARM_LAND"])
            if delay > 0 and t_s - max(self._landed_at_s, self._armed_at_s) >= delay:
                self._disarm(t_s, "auto-disarmed (landed)", "Disarmed after landing")
                self._after_landing_disarm(t_s)
        elif self.landed and not self.took_off:
            delay = float(p["COM_DISARM_PRFLT"])
            if delay > 0 and t_s - self._armed_at_s >= delay:
                self._disarm(t_s, "auto-disarmed (no takeoff)", "Disarmed: no takeoff")

    def _after_landing_disarm(self, t_s: float) -> None:
        # PX4 stays in the mode it landed in (e.g. AUTO.LAND) until told otherwise.
        del t_s
        if self.failsafe == "battery":
            self.failsafe = None
