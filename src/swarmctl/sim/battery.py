"""Battery model: open-circuit-voltage curve, internal resistance, charge depletion.

The pack is ``cells`` lithium-polymer cells in series. Terminal voltage is

    V = cells * OCV(soc) - I * R_int

and the state of charge falls by the integrated current. Both the mock PX4 and the fast
simulator use this model; the plant reads the terminal voltage to scale the thrust the
motors can deliver (voltage sag reduces available thrust).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

#: Resting LiPo cell voltage [V] against state of charge [0..1] (typical 1C discharge curve).
LIPO_OCV_CURVE: tuple[tuple[float, float], ...] = (
    (0.00, 3.27),
    (0.05, 3.50),
    (0.10, 3.61),
    (0.20, 3.69),
    (0.30, 3.73),
    (0.40, 3.77),
    (0.50, 3.80),
    (0.60, 3.84),
    (0.70, 3.89),
    (0.80, 3.96),
    (0.90, 4.06),
    (1.00, 4.20),
)


@dataclass(frozen=True)
class BatteryParams:
    """Electrical parameters of a battery pack.

    Attributes
    ----------
    cells : int
        Number of cells in series (3 = a 3S LiPo).
    capacity_ah : float
        Usable capacity [A h].
    internal_resistance_ohm : float
        Pack internal resistance [ohm]; the cause of voltage sag under load.
    ocv_curve : tuple of (soc, cell_voltage_v)
        Open-circuit cell voltage [V] against state of charge [0..1], increasing in soc.
    avionics_current_a : float
        Constant current drawn by flight controller, companion computer and radios [A].
    """

    cells: int = 3
    capacity_ah: float = 0.85
    internal_resistance_ohm: float = 0.06
    ocv_curve: tuple[tuple[float, float], ...] = LIPO_OCV_CURVE
    avionics_current_a: float = 0.4

    def __post_init__(self) -> None:
        if self.cells < 1:
            raise ValueError(f"cells must be >= 1, got {self.cells}")
        if not self.capacity_ah > 0:
            raise ValueError(f"capacity_ah must be > 0, got {self.capacity_ah}")
        if self.internal_resistance_ohm < 0:
            raise ValueError("internal_resistance_ohm must be >= 0")
        socs = [p[0] for p in self.ocv_curve]
        if socs != sorted(socs) or socs[0] > 0.0 or socs[-1] < 1.0:
            raise ValueError("ocv_curve must be sorted by soc and span 0..1")

    @property
    def full_voltage_v(self) -> float:
        """Open-circuit pack voltage when full [V]."""
        return self.cells * self.ocv_curve[-1][1]

    @property
    def empty_voltage_v(self) -> float:
        """Open-circuit pack voltage when empty [V]."""
        return self.cells * self.ocv_curve[0][1]


@dataclass
class Battery:
    """A battery pack being discharged.

    Parameters
    ----------
    params : BatteryParams
        Pack parameters.
    soc : float
        Initial state of charge [0..1].

    Attributes
    ----------
    current_a : float
        Current of the last step [A].
    voltage_v : float
        Terminal voltage under the last step's load [V].
    consumed_ah : float
        Charge drawn since creation [A h].
    energy_wh : float
        Energy delivered at the terminals since creation [W h].
    """

    params: BatteryParams = field(default_factory=BatteryParams)
    soc: float = 1.0
    current_a: float = 0.0
    voltage_v: float = 0.0
    consumed_ah: float = 0.0
    energy_wh: float = 0.0

    def __post_init__(self) -> None:
        self.soc = float(np.clip(self.soc, 0.0, 1.0))
        self._soc_list = [float(p[0]) for p in self.params.ocv_curve]
        self._v_list = [float(p[1]) for p in self.params.ocv_curve]
        self.voltage_v = self.open_circuit_voltage_v()

    def open_circuit_voltage_v(self) -> float:
        """Resting pack voltage at the present state of charge [V] (linear in the OCV curve)."""
        # scalar interpolation (bisect): called every plant substep, np.interp costs 10x more
        socs, volts = self._soc_list, self._v_list
        soc = self.soc
        if soc < socs[0]:
            soc = socs[0]
        elif soc > socs[-1]:
            soc = socs[-1]
        k = bisect.bisect_right(socs, soc)
        k = 1 if k < 1 else (len(socs) - 1 if k > len(socs) - 1 else k)
        s0, s1 = socs[k - 1], socs[k]
        v = volts[k] if s1 <= s0 else volts[k - 1] + (volts[k] - volts[k - 1]) * (soc - s0) / (s1 - s0)
        return self.params.cells * v

    @property
    def remaining(self) -> float:
        """Remaining charge as a fraction [0..1] (what PX4 reports as ``remaining``)."""
        return self.soc

    @property
    def cell_voltage_v(self) -> float:
        """Terminal voltage per cell [V]."""
        return self.voltage_v / self.params.cells

    @property
    def depleted(self) -> bool:
        """True when no charge is left (the pack then delivers 0 V: the motors stop)."""
        return self.soc <= 0.0

    def step(self, dt_s: float, load_current_a: float) -> None:
        """Draw ``load_current_a`` (motors) plus the avionics current for ``dt_s`` seconds.

        Parameters
        ----------
        dt_s : float
            Step length [s], >= 0.
        load_current_a : float
            Motor current [A], >= 0.
        """
        if self.depleted:  # the ESCs' low-voltage cutoff: no more power at all
            self.current_a = 0.0
            self.voltage_v = 0.0
            return
        params = self.params
        current_a = max(0.0, float(load_current_a)) + params.avionics_current_a
        self.current_a = current_a
        voltage_v = max(0.0, self.open_circuit_voltage_v() - current_a * params.internal_resistance_ohm)
        self.voltage_v = voltage_v
        d_ah = current_a * dt_s / 3600.0
        self.consumed_ah += d_ah
        self.energy_wh += voltage_v * d_ah
        self.soc = max(0.0, self.soc - d_ah / params.capacity_ah)
