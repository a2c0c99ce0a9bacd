"""swarmctl.config and swarmctl.graph: every error kind names the file, the key and the reason."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from swarmctl.config import SHIPPED_CONFIGS, ConfigError, load_swarm, resolve_config_path
from swarmctl.graph import SwarmGraph
from test_config_bounds import dump_yaml

BASE = yaml.safe_load((SHIPPED_CONFIGS / "three_chain.yaml").read_text())
BASE["control"]["leader"]["gains"] = {"kp": 1.0, "ki": 2.0, "kd": 0.01, "tau_f_s": 0.022}


def write(tmp_path: Path, data: dict, name: str = "swarm.yaml") -> Path:
    p = tmp_path / name
    p.write_text(dump_yaml(data))
    return p


def mutated(**changes) -> dict:
    data = copy.deepcopy(BASE)
    for path, value in changes.items():
        node = data
        keys = path.split("__")
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        last = keys[-1]
        if value is DELETE:
            del node[int(last) if last.isdigit() else last]
        else:
            node[int(last) if last.isdigit() else last] = value
    return data


DELETE = object()


def problems_of(tmp_path: Path, data: dict) -> str:
    p = write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_swarm(p)
    text = str(info.value)
    assert all(line.startswith(str(p)) for line in text.splitlines()), text
    return text


@pytest.mark.parametrize("name", ["three_chain.yaml", "leader_follower.yaml", "star.yaml"])
def test_shipped_configs_load_and_satisfy_assumption_1(name):
    cfg = load_swarm(name)  # bare name: found among the shipped configs
    graph = SwarmGraph.from_config(cfg)
    assert graph.problems() == []
    assert graph.topological_order()[0] == cfg.leader.id
    gains = cfg.leader_gains()
    assert gains.ki > 0 and gains.tau_f_s > 0


def test_every_shipped_key_has_a_comment():
    for path in SHIPPED_CONFIGS.glob("*.yaml"):
        for n, line in enumerate(path.read_text().splitlines(), 1):
            stripped = line.strip()
            if not stripped or stripped.startswith("#"):
                continue
            if stripped.startswith("- ") and "->" in stripped:  # an edge: the edges key explains them
                continue
            assert "#" in line, f"{path.name}:{n}: key without a comment: {line!r}"


def test_three_chain_graph_is_the_papers_experiment_5():
    graph = SwarmGraph.from_config(load_swarm("three_chain.yaml"))
    assert graph.depth() == {"leader": 0, "f1": 1, "f2": 2}
    assert [graph.law(n) for n in ("leader", "f1", "f2")] == ["pid", "eq6a", "eq10"]


def test_unknown_key_with_did_you_mean(tmp_path):
    data = mutated()
    data["control"]["dmrac"]["gama"] = 0.1
    text = problems_of(tmp_path, data)
    assert "control.dmrac.gama: unknown key (did you mean 'gamma'?)" in text


def test_unknown_top_level_key(tmp_path):
    data = mutated()
    data["loop_rate"] = 50
    assert "loop_rate: unknown key (did you mean 'loop_rate_hz'?)" in problems_of(tmp_path, data)


def test_wrong_type(tmp_path):
    text = problems_of(tmp_path, mutated(loop_rate_hz="fast"))
    assert "loop_rate_hz: expected a number [Hz], got 'fast'" in text


def test_wrong_type_bool(tmp_path):
    text = problems_of(tmp_path, mutated(control__dmrac__bias="yes please"))
    assert "control.dmrac.bias: expected true or false" in text


def test_missing_field(tmp_path):
    text = problems_of(tmp_path, mutated(drones__1__url=DELETE))
    assert "drones[1].url: missing required key (a string)" in text


def test_missing_top_level(tmp_path):
    assert "swarm: missing required key" in problems_of(tmp_path, mutated(swarm=DELETE))


def test_out_of_range(tmp_path):
    text = problems_of(tmp_path, mutated(drones__2__sim__payload_kg=-0.1))
    assert "drones[2].sim.payload_kg: expected a number >= 0 [kg], got -0.1" in text


def test_out_of_range_rate(tmp_path):
    assert "loop_rate_hz: expected a number <= 250 [Hz]" in problems_of(tmp_path, mutated(loop_rate_hz=1000))


def test_bad_choice(tmp_path):
    text = problems_of(tmp_path, mutated(drones__0__role="boss"))
    assert "drones[0].role: expected one of 'leader', 'follower', got 'boss'" in text


def test_duplicate_id(tmp_path):
    text = problems_of(tmp_path, mutated(drones__2__id="f1"))
    assert "drones[2].id: duplicate id 'f1' (also drones[1])" in text


def test_duplicate_system_id(tmp_path):
    text = problems_of(tmp_path, mutated(drones__2__system_id=2))
    assert "drones[2].system_id: duplicate system id 2 (also drones[1])" in text


def test_duplicate_port(tmp_path):
    text = problems_of(tmp_path, mutated(drones__2__url="udpin://127.0.0.1:14541"))
    assert "drones[2].url: duplicate udp port 14541 (also drones[1])" in text


def test_rejected_url(tmp_path):
    text = problems_of(tmp_path, mutated(drones__2__url="udpin://:14542"))
    assert "drones[2].url: MAVSDK 4 rejects 'udpin://:14542'" in text


def test_non_hurwitz_reference_model(tmp_path):
    text = problems_of(tmp_path, mutated(control__dmrac__a_m=[[0, 1], [25, -8]]))
    assert "control.dmrac.a_m: expected a Hurwitz matrix" in text


def test_yaml_syntax_error_names_line(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("swarm: x\ndrones: [\n")
    with pytest.raises(ConfigError) as info:
        load_swarm(p)
    assert str(info.value).startswith(f"{p}: line ")
    assert "invalid YAML" in str(info.value)


def test_missing_file_lists_shipped():
    with pytest.raises(ConfigError) as info:
        resolve_config_path("no_such_swarm.yaml")
    assert "no such file" in str(info.value) and "three_chain.yaml" in str(info.value)


def test_missing_gains_file(tmp_path):
    text = problems_of(tmp_path, mutated(control__leader__gains="nowhere.yaml"))
    assert "control.leader.gains: gains file" in text and "swarmctl tune" in text


# ---------------------------------------------------------------- graph (Assumption 1)

def test_two_leaders(tmp_path):
    text = problems_of(tmp_path, mutated(drones__1__role="leader"))
    assert "drones: expected exactly one drone with role leader, found 2 (leader, f1)" in text


def test_no_leader(tmp_path):
    text = problems_of(tmp_path, mutated(drones__0__role="follower", edges=["f1 -> f2"]))
    assert "found 0" in text


def test_cycle_is_named(tmp_path):
    data = mutated(edges=["leader -> f1", "f1 -> f2", "f2 -> f1"])
    text = problems_of(tmp_path, data)
    assert "cycle: f1 -> f2 -> f1" in text


def test_unreachable_followers_are_named(tmp_path):
    data = mutated(edges=["leader -> f1"])
    text = problems_of(tmp_path, data)
    assert "unreachable: f2" in text


def test_edge_to_unknown_drone(tmp_path):
    text = problems_of(tmp_path, mutated(edges=["leader -> f1", "f1 -> f9"]))
    assert "edges[1]: 'f1 -> f9': unknown drone 'f9'" in text


def test_malformed_edge(tmp_path):
    text = problems_of(tmp_path, mutated(edges=["leader -> f1", "f1 to f2"]))
    assert "edges[1]: expected an edge 'from -> to', got 'f1 to f2'" in text


def test_in_degree_beyond_the_laws(tmp_path):
    text = problems_of(tmp_path, mutated(edges=["leader -> f1", "leader -> f2", "f1 -> f2"]))
    assert "follower 'f2' has 2 in-neighbours (leader, f1)" in text


def test_leader_with_in_neighbour(tmp_path):
    text = problems_of(tmp_path, mutated(edges=["leader -> f1", "f1 -> f2", "f2 -> leader"]))
    assert "cycle: leader -> f1 -> f2 -> leader" in text


def test_graph_from_edges_depths():
    g = SwarmGraph.from_edges("L", [("L", "a"), ("a", "b"), ("L", "c"), ("b", "d")])
    assert g.problems() == []
    assert g.depth() == {"L": 0, "a": 1, "c": 1, "b": 2, "d": 3}
    order = g.topological_order()
    for a, b in g.edges:
        assert order.index(a) < order.index(b)


# ---------------------------------------------------------------- the CLI

def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "swarmctl.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def test_check_cli_bad_file_exits_2_without_traceback(tmp_path):
    data = mutated(edges=["leader -> f1", "f1 -> f2", "f2 -> f1"])
    p = write(tmp_path, data)
    proc = run_cli("check", "--graph", str(p))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert f"{p}: edges: the graph must be acyclic (Assumption 1); cycle: f1 -> f2 -> f1" in proc.stderr


def test_check_cli_prints_graph(tmp_path):
    proc = run_cli("check", "--graph", "three_chain.yaml", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "OK" in lines[0]
    assert [ln.split()[0] for ln in lines[2:5]] == ["leader", "f1", "f2"]
    assert lines[4].split()[2] == "2"  # f2 is at depth 2
    assert lines[5] == f"control.leader.gains: {SHIPPED_CONFIGS / 'models' / 'paper_vz_gains.yaml'}"
    assert lines[6] == "control.dmrac.nominal_model: the paper's G_vz (built in)"
    assert lines[7] == ("envelope: a drone lands past 1 m horizontally from its hold point, above 10 m (below 0.3 m "
                        "in the profile), past |v_z| 3 m/s, or 5 s off the bus")
    assert lines[8:] == ["when an in-neighbour is lost:", "  f1: holds, then lands", "  f2: re-attaches to leader",
                         "when the leader is lost: nobody takes the lead: its followers hold, then land"]


def test_check_warns_on_what_the_backend_ignores_or_cannot_use(tmp_path):
    """issue 33: a leftover ``sitl:`` section on the mock, the embedded broker on real vehicles."""
    from swarm_configs import swarm_config

    path = swarm_config(tmp_path, edit=lambda d: d.update(sitl={"px4_dir": "/opt/px4"}))
    data = json.loads(run_cli("check", "--graph", str(path), "--json", cwd=tmp_path).stdout)
    assert data["warnings"] == ["sitl: is set but backend is mock: it is ignored"]
    path = swarm_config(tmp_path, edit=lambda d: d.update(backend="hardware"))
    data = json.loads(run_cli("check", "--graph", str(path), "--json", cwd=tmp_path).stdout)
    assert data["warnings"][0].startswith("backend hardware with the embedded broker"), data["warnings"]
    shipped = str(SHIPPED_CONFIGS / "three_chain.yaml")
    assert json.loads(run_cli("check", "--graph", shipped, "--json", cwd=tmp_path).stdout)["warnings"] == []


def test_check_warns_when_a_copied_configs_gains_are_the_shipped_ones(tmp_path):
    """issue 33: a copied config whose gains file was deleted silently flew the shipped airframe's
    gains; ``check`` now says which files it resolved and warns on the fallback."""
    dest = tmp_path / "lab"
    assert run_cli("init", str(dest), "--from", "three_chain_sitl.yaml", cwd=tmp_path).returncode == 0
    proc = run_cli("check", "--graph", str(dest / "three_chain_sitl.yaml"), cwd=tmp_path)
    assert f"control.leader.gains: {dest / 'models' / 'sih_vz_gains.yaml'}" in proc.stdout
    assert "warning" not in proc.stdout.replace("px4_params does not set", "")
    (dest / "models" / "sih_vz_gains.yaml").unlink()
    proc = run_cli("check", "--graph", str(dest / "three_chain_sitl.yaml"), "--json", cwd=tmp_path)
    data = json.loads(proc.stdout)
    assert data["files"]["control.leader.gains"] == str(SHIPPED_CONFIGS / "models" / "sih_vz_gains.yaml")
    assert [w for w in data["warnings"] if w.startswith("control.leader.gains: models/sih_vz_gains.yaml is not next "
                                                        "to the config")], data["warnings"]


def test_check_cli_shows_the_successor_and_the_fallbacks(tmp_path):
    from swarm_configs import swarm_config

    path = swarm_config(tmp_path, edit=lambda d: d.update(network={"successor": "f1", "fallbacks": {"f2": ["leader"]}}))
    proc = run_cli("check", "--graph", str(path), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "  f2: re-attaches to leader" in proc.stdout and "when the leader is lost: f1 takes the lead" in proc.stdout
    proc = run_cli("check", "--graph", str(path), "--json", cwd=tmp_path)
    data = json.loads(proc.stdout)
    assert data["successor"] == "f1" and data["drones"]["f2"]["reattaches_to"] == ["leader"]
