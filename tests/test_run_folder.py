"""A run folder from a mock flight is self-contained: the resolved config flies from anywhere, the
record names every version, the tick logs go on through touchdown and disarm with one column per
adaptive parameter, and ``swarmctl report`` rebuilds it into one HTML page with every figure inside."""

from __future__ import annotations

import base64
import hashlib
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from swarm_configs import swarmctl
from swarmctl import __version__
from swarmctl.config import load_swarm
from swarmctl.flight_log import read_log
from swarmctl.log_schema import GAIN_COLUMN_PREFIX, gain_names
from swarmctl.run_plots import FIGURES, FORMATS

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run_dir(shipped_chain_flight) -> Path:
    """The folder of one three_chain flight on the mock fleet (free ports, embedded broker, every figure
    format): the shipped chain's flight of tests/test_fly_e2e.py (tests/conftest.py), flown once."""
    summary, folder = shipped_chain_flight
    assert summary["exit_code"] == 0 and summary["all_landed"], summary
    return folder


def test_layout(run_dir):
    names = {p.name for p in run_dir.iterdir()}
    for d in ("leader", "f1", "f2"):
        assert {f"{d}.csv", f"{d}.events.jsonl"} <= names
    assert {"config.yaml", "run.json", "summary.json", "summary.md", "broker.txt"} <= names
    assert {f"{fig}.{fmt}" for fig in FIGURES for fmt in FORMATS} <= names
    assert (run_dir / "vz.svg").read_text().lstrip().startswith(("<?xml", "<svg"))
    assert (run_dir / "vz.pdf").read_bytes()[:4] == b"%PDF"


@pytest.mark.parametrize(("formats", "expected"), [((), set()), (("png",), {"png"})])
def test_the_summary_with_fewer_figure_formats(run_dir, tmp_path, formats, expected):
    """``fly --figures png|none``: the same summary, only those figures."""
    from swarmctl.report import summarize

    copy = tmp_path / run_dir.name
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns(*(f"*.{fmt}" for fmt in FORMATS)))
    cfg = load_swarm(copy / "config.yaml")
    summary = summarize(copy, cfg, formats=formats)
    assert summary["drones"].keys() == json.loads((run_dir / "summary.json").read_text())["drones"].keys()
    written = {p.suffix[1:] for p in copy.iterdir() if p.suffix[1:] in FORMATS}
    assert written == expected
    assert {f"{fig}.png" for fig in FIGURES} <= {p.name for p in copy.iterdir()} or "png" not in expected


def test_record_names_versions_commit_vehicles_and_files(run_dir):
    rec = json.loads((run_dir / "run.json").read_text())
    assert rec["run_id"] == run_dir.name and rec["exit_code"] == 0
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", rec["started_utc"]) and rec["duration_s"] > 10
    assert rec["versions"]["swarmctl"] == __version__ and rec["versions"]["mavsdk"].startswith("4.")
    for d in ("leader", "f1", "f2"):  # the mock's AUTOPILOT_VERSION, read through MAVSDK's Info plugin
        assert rec["vehicles"][d]["flight_sw"] == "1.16.0", rec["vehicles"]
    source = rec["config"]["source"]
    assert source["sha256"] == hashlib.sha256(Path(source["path"]).read_bytes()).hexdigest()
    gains = rec["config"]["files"]["control.leader.gains"]
    assert gains["sha256"] == hashlib.sha256(Path(gains["path"]).read_bytes()).hexdigest()
    if (ROOT / ".git").exists():
        head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
        assert rec["git"]["sha"] == head.strip()


def test_the_resolved_config_checks_and_flies_the_same_from_anywhere(run_dir, tmp_path):
    copy = tmp_path / "elsewhere.yaml"
    shutil.copy(run_dir / "config.yaml", copy)
    p = swarmctl("check", "--graph", str(copy), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    source = json.loads((run_dir / "run.json").read_text())["config"]["source"]["path"]
    cfg, flown = load_swarm(copy), load_swarm(source)
    assert cfg.leader_gains() == flown.leader_gains() and cfg.profile == flown.profile and cfg.drones == flown.drones


def test_tick_log_goes_through_touchdown_and_disarm(run_dir):
    for d, law in (("leader", "pid"), ("f1", "eq6a"), ("f2", "eq10")):
        cols = read_log(run_dir / f"{d}.csv")
        modes = cols["mode"]
        first_land = modes.index("land")
        t_land = [t for t, m in zip(cols["t_s"], modes, strict=True) if m == "land"]
        assert t_land[-1] - t_land[0] > 2.0, d  # the descent is logged, not only its first tick
        assert modes[-1] == "landed" and cols["armed"][-1] == 0 and len(modes) > first_land + 20
        assert cols["armed"][first_land] == 1  # still armed when the landing starts
        for name in ("t_s", "mode", "u_n", "exc_n", "vz_mps"):  # what `swarmctl identify` reads
            assert name in cols
        theta = [c for c in cols if c.startswith(GAIN_COLUMN_PREFIX)]
        assert theta == [GAIN_COLUMN_PREFIX + n for n in gain_names(law)]
        for c in theta:  # plain numbers, one per row: pandas and PlotJuggler plot them
            assert all(isinstance(v, float) for v in cols[c])
    lead = read_log(run_dir / "leader.csv")
    climb = [r for r, m in zip(lead["vz_ref_mps"], lead["mode"], strict=True) if m == "climb"]
    assert climb[0] < -0.5  # the reference of the climb is the altitude loop's command, not 0


@pytest.mark.alone  # renders every figure in a subprocess: a core for seconds (a flight beside it starved, 2026-12-22)
def test_report_rebuilds_the_folder_into_one_html_with_every_figure(run_dir, tmp_path):
    folder = tmp_path / run_dir.name
    shutil.copytree(run_dir, folder)
    for name in ("summary.json", "summary.md", *(f"{f}.png" for f in FIGURES)):
        (folder / name).unlink()  # rebuilt from the logs, the config and the event logs alone
    p = swarmctl("report", str(folder), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    html = (folder / "report.html").read_text()
    images = re.findall(r"<img [^>]*src='data:image/png;base64,([A-Za-z0-9+/=]+)'", html)
    assert len(images) == len(FIGURES)
    assert all(base64.b64decode(data)[:8] == b"\x89PNG\r\n\x1a\n" for data in images)
    assert not re.search(r"(src|href)=['\"](?!data:)", html)  # nothing outside the file
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["exit_code"] == 0 and summary["drones"]["f2"]["mode"] == "landed"
    for d in ("leader", "f1", "f2"):
        assert f"<td>{d}</td>" in html and "PX4 1.16.0" in html
    assert "Flight summary: three_chain" in html and "Mode changes" in html


def test_report_refuses_a_folder_that_is_not_a_run(tmp_path):
    p = swarmctl("report", str(tmp_path), cwd=tmp_path)
    assert p.returncode == 2 and "not a run folder" in p.stderr and "Traceback" not in p.stderr
