"""swarmctl.config: each cross-field rule refuses under its key with its reason, and lets its edge through.

One case per rule of ``_check_swarm`` (drones, ids, URLs and ports, duplicates, edges, the DMRAC
matrices, thrust limits, failsafe timers, broker and TLS, start altitude, hold positions, PX4
parameters). A refused case asserts the problem under the rule's key, word for word; the
neighbouring accepted case (a limit exactly met, a port at the end of its range) loads.
"""

from __future__ import annotations

import copy
import math

import pytest

from swarmctl.config import ConfigError, load_swarm
from swarmctl.control.followers import adaptive_config, make_follower_law
from swarmctl.model import nominal_companion_model
from test_config_bounds import BASE, dump_yaml, load_with

REFUSED = [
    (("drones",), [], "drones", "expected at least one drone"),
    (("drones",), "leader", "drones", "expected a list of drones, got 'leader'"),
    (("drones", 2, "id"), "f 2", "drones[2].id", "expected 1-32 characters of [A-Za-z0-9_-], got 'f 2'"),
    (("drones", 2, "url"), "http://0.0.0.0:14542", "drones[2].url",
     "expected a MAVSDK URL such as udpin://0.0.0.0:14541, got 'http://0.0.0.0:14542'"),
    (("drones", 2, "url"), "udpin://:14542", "drones[2].url",
     "MAVSDK 4 rejects 'udpin://:14542': write udpin://0.0.0.0:PORT"),
    (("drones", 2, "url"), "udpin://0.0.0.0:65536", "drones[2].url",
     "expected a port in 1..65535, got 65536 in 'udpin://0.0.0.0:65536'"),
    (("drones", 2, "url"), "udpin://0.0.0.0:0", "drones[2].url", "expected a port in 1..65535, got 0 in 'udpin://0.0.0.0:0'"),
    (("drones", 2, "id"), "f1", "drones[2].id", "duplicate id 'f1' (also drones[1])"),
    (("drones", 2, "system_id"), 1, "drones[2].system_id", "duplicate system id 1 (also drones[0])"),
    (("drones", 2, "url"), "udpin://127.0.0.1:14540", "drones[2].url", "duplicate udp port 14540 (also drones[0])"),
    (("edges",), "leader -> f1", "edges", "expected a list of 'from -> to' strings, got 'leader -> f1'"),
    (("control", "dmrac", "a_m"), [[0.0, 1.0], [0.0, -1.0]], "control.dmrac.a_m", None),  # an eigenvalue at 0
    (("control", "dmrac", "q"), [[1.0, 0.5], [0.0, 1.0]], "control.dmrac.q",
     "expected a symmetric positive definite matrix"),
    (("control", "dmrac", "q"), [[1.0, 0.0], [0.0, 0.0]], "control.dmrac.q",
     "expected a symmetric positive definite matrix"),
    (("control", "thrust", "thrust_min"), 0.9, "control.thrust.thrust_min", "expected thrust_min < thrust_max"),
    (("failsafe", "neighbour_stale_s"), 10.0, "failsafe.neighbour_stale_s",
     "expected less than failsafe.neighbour_lost_s (10 s), got 10 s"),
    (("profile", "start_altitude_m"), 0.3, "profile.start_altitude_m",
     "expected between failsafe.min_altitude_m (0.3) and failsafe.max_altitude_m (10), got 0.3"),
    (("profile", "start_altitude_m"), 10.0, "profile.start_altitude_m",
     "expected between failsafe.min_altitude_m (0.3) and failsafe.max_altitude_m (10), got 10"),
    (("drones", 1, "hold_ned_m"), [1.0], "drones[1].hold_ned_m", "expected [north, east] in metres or null, got [1.0]"),
    (("drones", 1, "hold_ned_m"), [1.0, 2.0, 3.0], "drones[1].hold_ned_m",
     "expected [north, east] in metres or null, got [1.0, 2.0, 3.0]"),
    (("drones", 1, "hold_ned_m"), [1.0, math.inf], "drones[1].hold_ned_m",
     "expected [north, east] in metres or null, got [1.0, inf]"),
    (("drones", 1, "hold_ned_m"), [1.0, "x"], "drones[1].hold_ned_m",
     "expected [north, east] in metres or null, got [1.0, 'x']"),
    (("px4_params",), {"mpc_thr_hover": 0.5}, "px4_params.mpc_thr_hover",
     "expected a PX4 parameter name (A-Z, 0-9, _; at most 16 characters)"),
    (("px4_params",), {"MPC_THR_HOVER": "half"}, "px4_params.MPC_THR_HOVER", "expected a finite number, got 'half'"),
    (("px4_params",), {"MPC_THR_HOVER": math.nan}, "px4_params.MPC_THR_HOVER", "expected a finite number, got nan"),
    (("edges",), ["leader f1"], "edges[0]", "expected an edge 'from -> to', got 'leader f1'"),
    (("control", "dmrac", "a_m"), [[0.0, 1.0]], "control.dmrac.a_m",
     "expected a finite numeric array of shape (2, 2), got [[0.0, 1.0]]"),
    (("control", "dmrac", "a_m"), [[0.0, 1.0], [-1.0, math.nan]], "control.dmrac.a_m",
     "expected a finite numeric array of shape (2, 2), got [[0.0, 1.0], [-1.0, nan]]"),
    (("control", "dmrac", "b_m"), [1.0], "control.dmrac.b_m",
     "expected a finite numeric array of shape (2,), got [1.0]"),
    (("control", "dmrac", "q"), [[1, "x"], [0, 1]], "control.dmrac.q",
     "expected a numeric array of shape (2, 2), got [[1, 'x'], [0, 1]]"),
    (("broker",), "http://host:1883", "broker",
     "expected mqtt://host:port or mqtts://host:port, got 'http://host:1883' (scheme must be mqtt:// or mqtts://)"),
    (("broker",), "http://host: 1883", "broker",  # a ': ' in the URL itself: the reason is still the last part
     "expected mqtt://host:port or mqtts://host:port, got 'http://host: 1883' (scheme must be mqtt:// or mqtts://)"),
    (("mocap", "dropout_warn_s"), 1.0, "mocap.dropout_warn_s",
     "expected less than mocap.dropout_land_s (1 s), got 1 s"),
]


def _problems(tmp_path, path, value) -> list[tuple[str, str]]:
    with pytest.raises(ConfigError) as err:
        load_with(tmp_path, path, value)
    return err.value.problems


@pytest.mark.parametrize(("path", "value", "key", "why"), REFUSED,
                         ids=[f"{c[2]}={c[1]!r}"[:60] for c in REFUSED])
def test_a_cross_field_rule_refuses_under_its_key(tmp_path, path, value, key, why):
    problems = _problems(tmp_path, path, value)
    mine = [p for p in problems if p[0] == key]
    assert len(mine) == 1, problems
    if why is not None:
        assert mine[0][1] == why


def test_matrix_and_broker_messages(tmp_path):
    (why,) = [w for k, w in _problems(tmp_path, ("control", "dmrac", "a_m"), [[0.0, 1.0], [0.0, -1.0]])
              if k == "control.dmrac.a_m"]
    assert why.startswith("expected a Hurwitz matrix (eigenvalues [")
    (why,) = [w for k, w in _problems(tmp_path, ("broker",), "http://user:secret@host:1883") if k == "broker"]
    assert why.startswith("expected mqtt://host:port or mqtts://host:port, got ") and "secret" not in why
    problems = _problems_with(tmp_path, {("broker",): "mqtt://host:1883", ("security", "tls"): True})
    assert ("broker", "security.tls is true: expected an mqtts:// URL, got 'mqtt://host:1883'") in problems


DELETE = object()


def _load_changed(tmp_path, changes: dict):
    """The base config with several keys changed at once (path -> value, or DELETE to leave it out)."""
    import copy

    from swarmctl.config import load_swarm
    from test_config_bounds import BASE, dump_yaml

    data = copy.deepcopy(BASE)
    for path, value in changes.items():
        node = data
        for k in path[:-1]:
            node = node[k] if isinstance(k, int) else node.setdefault(k, {})
        if value is DELETE:
            del node[path[-1]]
        else:
            node[path[-1]] = value
    p = tmp_path / "changed.yaml"
    p.write_text(dump_yaml(data))
    return load_swarm(p)


def _problems_with(tmp_path, changes: dict) -> list[tuple[str, str]]:
    with pytest.raises(ConfigError) as err:
        _load_changed(tmp_path, changes)
    return err.value.problems


@pytest.mark.parametrize("key", ["drones", "edges"])
def test_a_missing_drones_or_edges_list_is_reported_once_as_missing(tmp_path, key):
    assert _problems_with(tmp_path, {(key,): DELETE}) == [(key, "missing required key (a list)")]


def test_sections_left_out_take_their_defaults_and_skip_their_rules(tmp_path):
    """No profile, failsafe or control section: nothing to cross-check, the defaults load."""
    cfg = _load_changed(tmp_path, {("profile",): DELETE})
    assert cfg.failsafe.min_altitude_m < cfg.profile.start_altitude_m < cfg.failsafe.max_altitude_m
    _load_changed(tmp_path, {("failsafe",): DELETE, ("control",): DELETE})


def test_sitl_backend_requires_each_drone_on_its_instance_port(tmp_path):
    """PX4 SITL instance n (system_id n + 1) sends to UDP 14540 + n; the mock backend has no such rule
    (the same URL loads there: test_the_edge_of_a_cross_field_rule_loads)."""
    problems = _problems_with(tmp_path, {("backend",): "sitl", ("drones", 2, "url"): "udpin://0.0.0.0:14545"})
    assert problems == [("drones[2].url", "SITL instance 2 (system_id 3) sends to UDP 14542: "
                                          "expected udpin://0.0.0.0:14542, got 'udpin://0.0.0.0:14545'")]


def test_the_mock_backend_refuses_a_link_its_vehicles_cannot_speak(tmp_path):
    """issue 33: a serial URL on the mock backend passed ``check`` and failed only when ``fly``
    started the mock fleet; it is a configuration error now, and loads on ``backend: hardware``."""
    problems = _problems_with(tmp_path, {("drones", 2, "url"): "serial:///dev/ttyACM0:57600"})
    assert problems == [("drones[2].url", "backend mock: the mock vehicle needs a udpin:// or udpout:// URL, "
                                          "got 'serial:///dev/ttyACM0:57600' (a serial or TCP link is for backend: "
                                          "hardware)")]
    cfg = _load_changed(tmp_path, {("backend",): "hardware", ("drones", 2, "url"): "serial:///dev/ttyACM0:57600",
                                   ("broker",): "mqtt://192.168.1.10:1883"})
    assert cfg.drones[2].url == "serial:///dev/ttyACM0:57600"


ACCEPTED = [
    (("drones", 2, "url"), "udpin://0.0.0.0:65535"),
    (("drones", 2, "url"), "udpin://0.0.0.0:1"),
    (("failsafe", "neighbour_stale_s"), 9.999),
    (("control", "thrust", "thrust_min"), 0.8999),
    (("profile", "start_altitude_m"), 0.30001),
    (("profile", "start_altitude_m"), 9.999),
    (("drones", 1, "hold_ned_m"), [1.0, -2]),
    (("drones", 1, "hold_ned_m"), None),
    (("px4_params",), {"MPC_THR_HOVER": 0.5, "COM_OF_LOSS_T": 1}),
    (("broker",), "mqtt://127.0.0.1:1883"),
    (("drones", 2, "url"), "udpin://0.0.0.0:14545"),  # backend mock: no SITL port rule
]


@pytest.mark.parametrize(("path", "value"), ACCEPTED, ids=[f"{c[0][-1]}={c[1]!r}" for c in ACCEPTED])
def test_the_edge_of_a_cross_field_rule_loads(tmp_path, path, value):
    load_with(tmp_path, path, value)


def test_a_zero_start_must_lie_inside_the_projection(tmp_path):
    """theta0: zeros with drift_guard: projection: at the default gamma 0.05 zero lies 20.92 from the
    eq. 6a followers' nominal matching gains (15.3 for eq. 10), outside theta_max 7, and the projection
    would move it at the first step; at gamma 0.5 (6.903) it loads, as it does with another guard."""
    problems = _problems(tmp_path, ("control", "dmrac", "theta0"), "zeros")
    assert problems == [("control.dmrac.theta_max", (
        "with theta0: zeros, the eq6a followers start 20.92 from the nominal matching gains in the projection's "
        "metric (Gamma^-1), outside theta_max = 7, where the projection would cut their learning short: "
        "raise theta_max above 20.92, or gamma"))]

    def load(edges=None, **dmrac):
        data = copy.deepcopy(BASE)
        data["control"]["dmrac"].update(theta0="zeros", **dmrac)
        data["edges"] = edges or data["edges"]
        (tmp_path / "zero.yaml").write_text(dump_yaml(data))
        return load_swarm(tmp_path / "zero.yaml")

    load(gamma=0.5, theta_max=6.904)
    with pytest.raises(ConfigError, match=r"start 6\.903 from"):
        load(gamma=0.5, theta_max=6.902)
    load(drift_guard="sigma")
    leader_only = ["leader -> f1", "leader -> f2"]  # eq. 6a followers only
    with pytest.raises(ConfigError, match=r"the eq6a followers start 20\.92 "):
        load(leader_only, theta_max=20.0)
    load(leader_only, theta_max=21.0)


def test_a_zero_start_is_checked_on_the_configs_own_model_for_every_law_in_its_graph(tmp_path):
    """On a model whose thrust is 10x the paper's (b = 300 > b_m), eq. 10's start is the farther
    (k_r21* = 1 against k_r* = 1/3): 4.70 against eq. 6a's 2.09 at gamma 0.05, and it is eq. 10 that
    the error names. The radius exactly at the distance loads (the start on the ellipsoid's edge)."""
    data = copy.deepcopy(BASE)
    data["control"]["dmrac"].update(theta0="zeros", theta_max=3.0,
                                    nominal_model={"num": [0.0, 300.0], "den": [1.0, 14.03, 3.099]})
    path = tmp_path / "strong.yaml"
    path.write_text(dump_yaml(data))
    with pytest.raises(ConfigError) as err:
        load_swarm(path)
    assert err.value.problems == [("control.dmrac.theta_max", (
        "with theta0: zeros, the eq10 followers start 4.704 from the nominal matching gains in the projection's "
        "metric (Gamma^-1), outside theta_max = 3, where the projection would cut their learning short: "
        "raise theta_max above 4.704, or gamma"))]
    assert str(err.value).startswith(f"{path}: control.dmrac.theta_max: ")
    data["control"]["dmrac"]["drift_guard"] = "none"
    path.write_text(dump_yaml(data))
    cfg = load_swarm(path)
    edge = make_follower_law("eq10", adaptive_config(cfg, -4.0, 4.0), -4.0, 4.0, theta0="zeros",
                             nominal=nominal_companion_model(*cfg.nominal_model())).prior_distance()
    data["control"]["dmrac"].update(drift_guard="projection", theta_max=edge)
    path.write_text(dump_yaml(data))
    load_swarm(path)  # exactly on the edge: inside
    data["drones"], data["edges"] = data["drones"][:1], []  # a leader alone: no follower law to check
    data["control"]["dmrac"]["theta_max"] = 1.0
    path.write_text(dump_yaml(data))
    load_swarm(path)
