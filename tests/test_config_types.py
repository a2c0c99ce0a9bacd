"""swarmctl.config: a value of the wrong type is refused with the key and what was expected, exactly.

One case per branch of the loader's type check (plain string, string in a union, control characters,
number in a union, list in a union, integer given as a float or a bool, a number that is not finite or
overflows a float, an integer beyond 64 bits, true/false, a choice, a list, a mapping, a section given
as null); each asserts the whole problem list, so a problem reported under another key, or with
another reason, fails.
"""

from __future__ import annotations

import math

import pytest

from swarmctl.config import ConfigError
from test_config_bounds import load_with

REFUSED = [
    (("swarm",), 5, "expected a string, got 5"),
    (("mocap", "server"), "a\x00b", "expected a string without control characters (NUL, newline, ...), got 'a\\x00b'"),
    (("control", "dmrac", "nominal_model"), "a\nb",  # str | TransferFunction: the string branch checks too
     "expected a string without control characters (NUL, newline, ...), got 'a\\nb'"),
    (("control", "leader", "gains"), 5, "expected a string or a mapping, got 5"),  # str | PidGains
    (("drones", 1, "sim", "mass_kg"), "heavy", "expected a number or null [kg], got 'heavy'"),  # float | None
    (("drones", 1, "sim", "mass_kg"), [1.0], "expected a number or null [kg], got [1.0]"),
    (("drones", 1, "hold_ned_m"), {"n": 1}, "expected a list or null [m], got {'n': 1}"),  # list | None
    (("drones", 1, "system_id"), 2.5, "expected an integer, got 2.5"),
    (("drones", 1, "system_id"), True, "expected an integer, got True"),  # a YAML bool is not a number
    (("loop_rate_hz",), "fast", "expected a number [Hz], got 'fast'"),
    (("loop_rate_hz",), math.nan, "expected a finite number [Hz], got nan"),
    (("loop_rate_hz",), math.inf, "expected a finite number [Hz], got inf"),
    (("loop_rate_hz",), -math.inf, "expected a finite number [Hz], got -inf"),
    (("loop_rate_hz",), 10**400, "expected a finite number [Hz], got an integer of 401 digits"),  # float() overflows
    (("drones", 1, "sim", "seed"), 2**63, "expected an integer that fits 64 bits, got 9223372036854775808"),
    (("control", "dmrac", "bias"), "yes", "expected true or false, got 'yes'"),
    (("backend",), "x", "expected one of 'mock', 'sitl', 'hardware', got 'x'"),
    (("control", "dmrac", "a_m"), "eye", "expected a list, got 'eye'"),
    (("px4_params",), [1], "expected a mapping, got [1]"),
]


@pytest.mark.parametrize(("path", "value", "why"), REFUSED,
                         ids=[f"{'.'.join(map(str, c[0]))}={c[1]!r}".replace("\\", "")[:50] for c in REFUSED])
def test_a_wrong_type_is_refused_under_its_key(tmp_path, path, value, why):
    with pytest.raises(ConfigError) as err:
        load_with(tmp_path, path, value)
    key = "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if i else p) for i, p in enumerate(path))
    assert err.value.problems == [(key, why)]


def test_values_of_the_right_type_in_a_union_or_as_whole_floats_load(tmp_path):
    assert load_with(tmp_path, ("drones", 1, "hold_ned_m"), [1.0, 2.0]).drones[1].hold_ned_m == [1.0, 2.0]
    cfg = load_with(tmp_path, ("drones", 1, "system_id"), 7.0)  # YAML 7.0 for an integer field
    assert cfg.drones[1].system_id == 7 and isinstance(cfg.drones[1].system_id, int)
    assert load_with(tmp_path, ("drones", 1, "sim", "mass_kg"), None).drones[1].sim.mass_kg is None
    assert load_with(tmp_path, ("drones", 1, "sim", "seed"), 2**63 - 1).drones[1].sim.seed == 2**63 - 1  # 64 bits
    # the 64-bit limit is the integers'; a number without upper bound (a gain) may be larger
    assert load_with(tmp_path, ("control", "leader", "gains", "kp"), 1e19).control.leader.gains.kp == 1e19


def test_a_section_given_as_null_takes_its_defaults(tmp_path):
    cfg = load_with(tmp_path, ("failsafe",), None)
    assert cfg.failsafe.max_abs_vz_mps == 3.0 and cfg.failsafe.neighbour_lost_s == 10.0
