"""Every bad input of issue 12 gets a ConfigError naming the file and key, and `swarmctl check` exits 2.

On main each of these raised a traceback (OverflowError, ValueError, RecursionError,
UnicodeDecodeError) or was silently accepted (port 99999, "not a url", duplicate keys,
neighbour_stale_s > neighbour_lost_s).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from swarmctl.config import SHIPPED_CONFIGS, ConfigError, load_swarm

BASE_TEXT = (SHIPPED_CONFIGS / "three_chain.yaml").read_text().replace(
    "models/paper_vz_gains.yaml", str(SHIPPED_CONFIGS / "models" / "paper_vz_gains.yaml"))


def _edited(**top) -> str:
    data = yaml.safe_load(BASE_TEXT)
    for dotted, value in top.items():
        node = data
        *parents, last = dotted.split("__")
        for k in parents:
            node = node[int(k)] if k.isdigit() else node.setdefault(k, {})
        node[int(last) if last.isdigit() else last] = value
    return yaml.safe_dump(data, sort_keys=False)


CASES = {
    "huge int": (_edited(loop_rate_hz=10**400), "loop_rate_hz", "finite number"),
    "huge int, integer key": (_edited(drones__0__system_id=10**30), "drones[0].system_id", "<= 254"),
    "huge int in a matrix": (_edited(control__dmrac__a_m=[[10**400, 1.0], [-100.0, -16.0]]), "control.dmrac.a_m",
                             "numeric array of shape (2, 2)"),  # found by bench/bench_fuzz.py
    "huge seed": (_edited(drones__0__sim__seed=2**70), "drones[0].sim.seed", "64 bits"),
    "NUL in the gains path": (_edited(control__leader__gains="gains\x00.yaml"), "control.leader.gains",
                              "control characters"),
    "deep nesting": ("swarm: " + "[" * 5000 + "]" * 5000 + "\n", "", "nest"),
    "deep block nesting": ("".join(f"{' ' * i}k{i}:\n" for i in range(200)) + " " * 200 + "v: 1\n", "",
                           "nested deeper"),
    "UDP port 99999": (_edited(drones__1__url="udpin://0.0.0.0:99999"), "drones[1].url", "1..65535"),
    "broker not a url": (_edited(broker="not a url"), "broker", "mqtt://host:port"),
    "broker bad port": (_edited(broker="mqtt://127.0.0.1:70000"), "broker", "mqtt://host:port"),
    "duplicate key": (BASE_TEXT.replace("loop_rate_hz: 50", "loop_rate_hz: 50\nloop_rate_hz: 250"), "line",
                      "duplicate key 'loop_rate_hz'"),
    "stale after lost": (_edited(failsafe={"neighbour_stale_s": 20.0, "neighbour_lost_s": 10.0}),
                         "failsafe.neighbour_stale_s", "less than failsafe.neighbour_lost_s"),
    "tls without mqtts": (_edited(security={"tls": True}, broker="mqtt://127.0.0.1:1883"), "broker", "mqtts://"),
    "alias bomb": ("a: &a [1,1,1,1,1,1,1,1,1,1]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a]\n"
                   "c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b,*b]\nd: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c,*c]\n"
                   "e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d,*d]\n", "", "more than"),
}
BYTES = {
    "binary file": b"\x00\x01\x02\xff\xfe" * 50,
    "Latin-1 file": BASE_TEXT.replace("# The paper's", "# Expérience: the paper's").encode("latin-1"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_text_is_a_config_error(tmp_path: Path, name: str):
    text, key, why = CASES[name]
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_swarm(p)
    msg = str(err.value)
    assert msg.startswith(str(p)) and key in msg and why in msg, msg
    assert "internal error" not in msg


@pytest.mark.parametrize("name", list(BYTES))
def test_undecodable_file_is_a_config_error(tmp_path: Path, name: str):
    p = tmp_path / "bad.yaml"
    p.write_bytes(BYTES[name])
    with pytest.raises(ConfigError, match="not UTF-8 text"):
        load_swarm(p)


def test_nul_in_the_config_path():
    with pytest.raises(ConfigError, match="NUL"):
        load_swarm("three\x00chain.yaml")


def test_check_exits_2_without_traceback(tmp_path: Path):
    for i, (text, _, _) in enumerate(CASES.values()):
        (tmp_path / f"{i}.yaml").write_text(text)
    (tmp_path / "bin.yaml").write_bytes(BYTES["binary file"])
    for p in sorted(tmp_path.glob("*.yaml")):
        proc = subprocess.run([sys.executable, "-m", "swarmctl.cli", "check", "--graph", str(p)],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (p.read_text()[:200], proc.stderr)
        assert "Traceback" not in proc.stderr and "configuration error" in proc.stderr
