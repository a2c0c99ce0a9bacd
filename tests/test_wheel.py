"""The wheel carries its configs and models: built from this checkout, installed into a fresh
virtual environment, it flies ``swarmctl fly --graph three_chain.yaml`` from an empty folder.

The fresh environment gets swarmctl from the wheel only; its dependencies come from the test
environment through a ``.pth`` entry (what ``--system-site-packages`` does for a system Python),
so the test does not download them. The wheel is built the way pip builds it for a user (PEP 517,
isolated: pip fetches the build backend from the index). Deselect with ``-m "not wheel"``.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import sysconfig
import time
import venv
import zipfile
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.wheel]

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_PORTS = (14540, 14541, 14542)  # three_chain.yaml as shipped


def ports_free(ports) -> bool:
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                return False
    return True


@pytest.mark.skipif(not (ROOT / "pyproject.toml").exists(), reason="not a source checkout")
@pytest.mark.alone  # builds a wheel and installs it into a venv before it flies: a core for tens of seconds
def test_wheel_installs_into_a_fresh_venv_and_flies_three_chain_from_an_empty_folder(tmp_path):
    wheels = tmp_path / "wheels"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(wheels), str(ROOT)],
                           capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = wheels.glob("swarmctl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"swarmctl/configs/three_chain.yaml", "swarmctl/configs/models/paper_vz_gains.yaml",
            "swarmctl/configs/models/sih_vz.yaml"} <= names

    env = tmp_path / "venv"
    venv.create(env, with_pip=False)
    # neither pip nor the fresh environment gets the caller's PYTHONPATH (a checkout's src/): with it,
    # the wheel was not installed ("No module named 'swarmctl'" in the venv)
    clean = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    python = env / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True, env=clean).stdout.strip()
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (Path(purelib) / "test-deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    install = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                              "--no-index", str(wheel)], capture_output=True, text=True, timeout=300, env=clean)
    assert install.returncode == 0, install.stderr[-3000:]
    where = subprocess.run([str(python), "-c", "import swarmctl.config as c; print(c.SHIPPED_CONFIGS)"],
                           capture_output=True, text=True, check=True, cwd=tmp_path, env=clean).stdout.strip()
    assert where.startswith(purelib), where  # the wheel's copy, not this checkout

    empty = tmp_path / "empty"
    empty.mkdir()
    deadline = time.monotonic() + 60  # a SITL session holds them for hours: 10 min only delayed the skip
    while not ports_free(SHIPPED_PORTS):  # a PX4 SITL or another shipped-port flight on this machine
        if time.monotonic() > deadline:
            pytest.skip(f"UDP ports {SHIPPED_PORTS} stayed busy for 60 s (PX4 SITL running?)")
        time.sleep(5)
    fly = subprocess.run([str(env / "bin" / "swarmctl"), "fly", "--graph", "three_chain.yaml", "--json", "--quiet"],
                         capture_output=True, text=True, cwd=empty, timeout=300, env=clean)
    assert fly.returncode == 0, f"exit {fly.returncode}\n{fly.stderr[-3000:]}"
    summary = json.loads(fly.stdout.strip().splitlines()[-1])
    assert summary["all_landed"] and summary["all_flew_profile"] and summary["exit_code"] == 0
    (run_dir,) = (empty / "runs").iterdir()
    record = json.loads((run_dir / "run.json").read_text())
    assert record["git"] is None  # an installed package, not a checkout
    assert record["config"]["source"]["path"].startswith(purelib)
