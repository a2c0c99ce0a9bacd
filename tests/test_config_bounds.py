"""swarmctl.config: every numeric range declared in the schema, at its ends, in both directions.

The cases are generated from the dataclasses' ``metadata`` (``lo``, ``hi``, ``lo_open`` of each
``_f(...)`` field), walked from :class:`SwarmConfig` down, so a bound added to the schema is tested
without touching this file. For every bounded field at its YAML key path:

* a closed end (``lo`` and every ``hi``): the end itself loads, the next float beyond it
  (``math.nextafter``; integers: one beyond) is refused with a problem naming the key and the end;
* an open lower end (``lo_open``): the end itself is refused, the next float above it loads.

"Loads" means no problem is reported on that key and none is an internal error; a cross-field rule
(e.g. ``thrust_min < thrust_max``) may still name its own key, which is not this test's subject.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import typing
from pathlib import Path

import pytest
import yaml

from swarmctl.config import SHIPPED_CONFIGS, ConfigError, DroneConfig, SwarmConfig, load_swarm

BASE = yaml.safe_load((SHIPPED_CONFIGS / "three_chain.yaml").read_text())
BASE["control"]["leader"]["gains"] = {"kp": 1.0, "ki": 2.0, "kd": 0.01, "tau_f_s": 0.022}
BASE["drones"][1]["sim"] = {**(BASE["drones"][1].get("sim") or {}), "truth": {}}

_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def dump_yaml(data) -> str:
    """``data`` as YAML text, through libyaml's emitter where PyYAML has it (the config tests write
    ~400 files; PyYAML's Python emitter was half of their time, and of every config mutant's)."""
    return yaml.dump(data, Dumper=_DUMPER)


def _dataclass_of(tp):
    """The dataclass a field holds (directly or in a union such as ``str | PidGains``), or None."""
    if dataclasses.is_dataclass(tp):
        return tp
    for arg in typing.get_args(tp):
        if dataclasses.is_dataclass(arg):
            return arg
    return None


def _numeric_of(tp):
    """int or float when the field holds a number (possibly ``| None``), else None."""
    for cand in (tp, *typing.get_args(tp)):
        if cand in (int, float):
            return cand
    return None


def bounded_fields(cls=SwarmConfig, path: tuple = ()) -> list[tuple[tuple, type, dict]]:
    """Every ``(key path, number type, metadata)`` with a range, under ``cls``."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.metadata.get("internal"):
            continue
        tp = hints[f.name]
        if cls is SwarmConfig and f.name == "drones":  # a list of DroneConfig: the second drone (a follower)
            out += bounded_fields(DroneConfig, (*path, "drones", 1))
            continue
        sub = _dataclass_of(tp)
        if sub is not None:
            out += bounded_fields(sub, (*path, f.name))
            continue
        num = _numeric_of(tp)
        if num is not None and (f.metadata.get("lo") is not None or f.metadata.get("hi") is not None):
            out.append(((*path, f.name), num, dict(f.metadata)))
    return out


def key_of(path: tuple) -> str:
    return "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if i else p) for i, p in enumerate(path))


def beyond(v, num, direction: float):
    """The closest value of type ``num`` past ``v`` towards ``direction`` (+inf or -inf)."""
    return v + (1 if direction > 0 else -1) if num is int else math.nextafter(float(v), direction)


CASES = []  # (path, value, None when accepted else the start of the expected reason, what)
for path, num, meta in bounded_fields():
    lo, hi, lo_open = meta["lo"], meta["hi"], meta["lo_open"]
    cast = int if num is int else float
    if lo is not None:
        if lo_open:
            CASES += [(path, cast(lo), f"expected a number > {lo:g}", "open lower end"),
                      (path, beyond(lo, num, math.inf), None, "just above the open lower end")]
        else:
            CASES += [(path, cast(lo), None, "closed lower end"),
                      (path, beyond(lo, num, -math.inf), f"expected a number >= {lo:g}", "just below")]
    if hi is not None:
        CASES += [(path, cast(hi), None, "upper end"),
                  (path, beyond(hi, num, math.inf), f"expected a number <= {hi:g}", "just above the upper end")]


#: Keys that a cross-field rule also checks, under the same key: at an end of its own range the value may
#: still break the relation with its partner (thrust_min = 1 can never be < thrust_max <= 1; the start
#: altitude must lie inside the failsafe envelope; drones[1].system_id = 1 is drones[0]'s id).
CROSS_FIELD = {"control.thrust.thrust_min", "profile.start_altitude_m", "failsafe.neighbour_stale_s",
               "mocap.dropout_warn_s", "drones[1].system_id"}


def load_with(tmp_path: Path, path: tuple, value):
    data = copy.deepcopy(BASE)
    node = data
    for k in path[:-1]:
        node = node[k] if isinstance(k, int) else node.setdefault(k, {})
    node[path[-1]] = value
    p = tmp_path / "swarm.yaml"
    p.write_text(dump_yaml(data))
    return load_swarm(p)


def test_the_walk_reaches_every_bounded_field_of_every_config_dataclass():
    """A bounded field in a dataclass the walk does not reach (a new section not hung under SwarmConfig
    the way the walk expects) would go untested: every one in swarmctl.config must be reached."""
    import swarmctl.config as config_module

    declared = {(cls.__name__, f.name) for cls in vars(config_module).values()
                if isinstance(cls, type) and dataclasses.is_dataclass(cls)
                for f in dataclasses.fields(cls)
                if f.metadata.get("lo") is not None or f.metadata.get("hi") is not None}
    reached = set()

    def walk(cls):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            sub = DroneConfig if (cls is SwarmConfig and f.name == "drones") else _dataclass_of(hints[f.name])
            if sub is not None:
                walk(sub)
            elif (cls.__name__, f.name) in declared:
                reached.add((cls.__name__, f.name))

    walk(SwarmConfig)
    assert reached == declared
    assert len(bounded_fields()) == len(declared) >= 70


def test_the_walk_finds_every_kind_of_bound():
    keys = {key_of(p): m for p, _, m in bounded_fields()}
    # one of each kind, at each depth: top level, nested, inside a drone, inside a union, an int
    for key in ("loop_rate_hz", "failsafe.max_abs_vz_mps", "failsafe.neighbour_stale_s", "drones[1].sim.mass_kg",
                "drones[1].sim.truth.extra_delay_s", "control.leader.gains.tau_f_s", "drones[1].system_id",
                "mocap.emulator.rate_hz", "security.freshness_s", "ulog.timeout_s"):
        assert key in keys, key
    assert keys["failsafe.neighbour_stale_s"]["lo_open"] and not keys["failsafe.min_altitude_m"]["lo_open"]


@pytest.mark.parametrize(("path", "value", "refused", "what"), CASES,
                         ids=[f"{key_of(c[0])}={c[1]!r}({c[3]})" for c in CASES])
def test_each_bound(tmp_path, path, value, refused, what):
    key = key_of(path)
    try:
        load_with(tmp_path, path, value)
        problems = []
    except ConfigError as err:
        problems = err.problems
    assert not [p for p in problems if p[0] == ""], f"internal error for {key} = {value!r}: {problems}"
    on_key = [why for k, why in problems if k == key]
    if refused is None:
        assert not [w for w in on_key if w.startswith("expected a number")], f"{key} = {value!r} ({what}): {on_key}"
        if key not in CROSS_FIELD:
            assert not on_key, f"{key} = {value!r} ({what}) refused: {on_key}"
    else:
        assert len(on_key) == 1, f"{key} = {value!r} ({what}) accepted; problems: {problems}"
        assert on_key[0].startswith(refused), (key, value, on_key[0])


def test_open_and_closed_ends_are_worded_differently(tmp_path):
    with pytest.raises(ConfigError) as open_end:
        load_with(tmp_path, ("failsafe", "telemetry_timeout_s"), 0.0)
    assert "failsafe.telemetry_timeout_s: expected a number > 0 [s], got 0.0" in str(open_end.value)
    with pytest.raises(ConfigError) as closed_end:
        load_with(tmp_path, ("failsafe", "min_altitude_m"), -0.001)
    assert "failsafe.min_altitude_m: expected a number >= 0 [m], got -0.001" in str(closed_end.value)
    with pytest.raises(ConfigError) as upper:
        load_with(tmp_path, ("failsafe", "max_abs_vz_mps"), 20.5)
    assert "failsafe.max_abs_vz_mps: expected a number <= 20 [m/s], got 20.5" in str(upper.value)
