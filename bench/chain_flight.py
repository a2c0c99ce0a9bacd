"""What the flight benches of issues 32-33 share (bench_reattach, bench_join, bench_hold,
bench_envelope): the machine line, an RMS that skips NaN, the shipped chain as editable data, and a
drone's tick-log rows. Not a bench itself."""

from __future__ import annotations

import csv
import os
import platform
from pathlib import Path

import numpy as np


def machine() -> str:
    """This machine and its load, for the first line of every bench's output."""
    load = os.getloadavg()
    return (f"{platform.node()} {platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"load {load[0]:.2f}/{load[1]:.2f}/{load[2]:.2f}")


def rms(x) -> float:
    """RMS of the finite values of ``x`` (NaN when none)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if len(x) else float("nan")


def chain_data(backend: str, duration_s: float) -> dict:
    """three_chain.yaml (``sitl``: three_chain_sitl.yaml) as data, its gains file made absolute so
    that a copy loads from anywhere, with a profile of ``duration_s``."""
    import yaml

    from swarmctl.config import resolve_config_path

    src = resolve_config_path("three_chain_sitl.yaml" if backend == "sitl" else "three_chain.yaml")
    data = yaml.safe_load(src.read_text())
    gains = data.get("control", {}).get("leader", {}).get("gains")
    if isinstance(gains, str):
        data["control"]["leader"]["gains"] = str((src.parent / gains).resolve())
    data["profile"]["duration_s"] = duration_s
    return data


def rows(run_dir: Path, drone: str, mode: str | None = None) -> list[dict]:
    """``drone``'s tick-log rows (only those in ``mode`` when given)."""
    with open(Path(run_dir) / f"{drone}.csv", newline="") as f:
        return [r for r in csv.DictReader(f) if mode is None or r["mode"] == mode]
