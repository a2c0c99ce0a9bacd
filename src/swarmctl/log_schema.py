"""The tick log's columns (domain): what every ``<drone>.csv`` of a run folder holds.

Rows go on at 10 Hz while PX4 lands the vehicle (mode ``land``, ``released``), until the ``landed``
row after touchdown and disarm; the agent commands nothing then, so its control columns are
empty. ``nb_age_s`` is the in-neighbour state's age since it was received (the receiver's clock);
``nb_delay_s`` its age since it was sent (the receiver's wall clock minus the sender's stamp: the
relay's delay plus ``nb_age_s``, offset by the two clocks' difference on different machines).
``effectiveness`` is the composite law's estimated control effectiveness (1: nominal; empty for a
drone without a DMRAC law).
"""

from __future__ import annotations

from swarmctl.control.dmrac import FollowerFollowerLaw, LeaderFollowerLaw

__all__ = ["GAIN_COLUMN_PREFIX", "LOG_COLUMNS", "gain_names", "log_columns"]

#: Columns of every tick log; a drone flying an adaptive law appends one column per adaptive
#: parameter (:func:`log_columns`).
LOG_COLUMNS = [
    "t_s", "mode", "z_m", "vz_mps", "az_mps2", "r_mps", "vz_ref_mps", "nb_vz_mps", "nb_az_mps2", "nb_u_n",
    "nb_age_s", "sync_err_mps", "u_n", "thrust_norm", "gain_norm", "battery_v", "battery_remaining",
    "battery_current_a", "px4_mode", "armed", "tick_dt_s", "xm_vz_mps", "mocap_age_s",
    "north_m", "east_m", "roll_sp_deg", "pitch_sp_deg", "exc_n", "nb_delay_s", "effectiveness",
]

#: Prefix of the adaptive-parameter columns, e.g. ``theta_k_x_vz`` (docs/control.md names them).
GAIN_COLUMN_PREFIX = "theta_"

_GAINS = {"eq6a": LeaderFollowerLaw.names, "mrac": LeaderFollowerLaw.names, "eq10": FollowerFollowerLaw.names}


def gain_names(law_kind: str) -> tuple[str, ...]:
    """Adaptive parameters of a law (``eq6a`` and ``mrac``: eq. 6a's, ``eq10``: eq. 10's; the PID
    laws have none)."""
    return _GAINS.get(law_kind, ())


def log_columns(law_kind: str) -> list[str]:
    """The tick-log header of a drone flying ``law_kind``: :data:`LOG_COLUMNS`, then one
    ``theta_<name>`` column per adaptive parameter."""
    return [*LOG_COLUMNS, *(GAIN_COLUMN_PREFIX + n for n in gain_names(law_kind))]
