"""What makes a run folder self-contained and reproducible.

``runs/<YYYYmmdd-HHMMSS>-<swarm>/`` gets, before anything flies:

* ``config.yaml`` — the resolved config (:func:`swarmctl.config.resolved_config`): every default
  explicit, the leader's gains and the followers' nominal model inlined, so ``swarmctl check`` and
  ``swarmctl fly --graph runs/<run>/config.yaml`` work from anywhere and fly the same swarm;
* ``run.json`` — the record: run id, start time, the command line (URLs redacted), the host, the
  versions of swarmctl, MAVSDK, pymavlink, Python and numpy, the git commit of the swarmctl
  checkout it ran from (with a ``dirty`` flag), and the source config and the gains / model files
  it named, each with its SHA-256.

and after the flight (:func:`finish_record`): the end time, the exit status, each vehicle's
software as its AUTOPILOT_VERSION reported it (the ``autopilot`` events of the agents) and the
PX4 flight logs (ULog) found in ``px4/``.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import platform
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import yaml

from swarmctl import __version__
from swarmctl.config import SwarmConfig, resolved_config

#: The record's file name in a run folder.
RECORD = "run.json"

#: Distributions whose versions the record names.
VERSIONED = ("mavsdk", "pymavlink", "numpy", "scipy", "aiomqtt", "amqtt")


def start_record(run_dir: Path, cfg: SwarmConfig, argv: list[str] | None = None) -> dict:
    """Write ``config.yaml`` (resolved) and ``run.json`` (the record) into ``run_dir``; return the record."""
    from swarmctl.bus.peer_bus import redact_url

    now = time.time()
    (run_dir / "config.yaml").write_text(
        f"# Resolved config of run {run_dir.name}, flown {_utc(now)} from {cfg.path}.\n"
        "# Every default explicit, gains and nominal model inlined: `swarmctl fly --graph` this file flies the\n"
        "# same swarm from anywhere. The file as written is recorded in run.json (config.source).\n"
        + yaml.safe_dump(resolved_config(cfg), sort_keys=False))
    argv = list(sys.argv if argv is None else argv)
    record = {
        "run_id": run_dir.name,
        "started_utc": _utc(now),
        "started_unix_s": round(now, 3),
        "command": [redact_url(a) if "://" in a else a for a in argv],
        "host": platform.node(),
        "platform": platform.platform(),
        "versions": {"swarmctl": __version__, "python": platform.python_version(), **_versions()},
        "event_loop": "uvloop" if type(asyncio.get_event_loop_policy()).__module__.startswith("uvloop") else "asyncio",
        "git": source_checkout(),
        "config": {"source": _file(Path(cfg.path)), "files": _named_files(cfg)},
    }
    write_record(run_dir, record)
    return record


def finish_record(run_dir: Path, cfg: SwarmConfig, exit_code: int) -> dict:
    """Add the end time, ``exit_code``, the vehicles' software and the PX4 logs to ``run.json``."""
    from swarmctl.flight_log import read_events

    record = read_record(run_dir)
    now = time.time()
    record["ended_utc"] = _utc(now)
    if "started_unix_s" in record:
        record["duration_s"] = round(now - record["started_unix_s"], 1)
    record["exit_code"] = int(exit_code)
    vehicles = {}
    for d in cfg.drones:
        events = run_dir / f"{d.id}.events.jsonl"
        found = [e for e in read_events(events) if e.get("event") == "autopilot"] if events.exists() else []
        if found:
            vehicles[d.id] = {k: v for k, v in found[-1].items() if k not in ("event", "t_s")}
    record["vehicles"] = vehicles
    record["px4_logs"] = sorted(str(p.relative_to(run_dir)) for p in (run_dir / "px4").rglob("*.ulg")) \
        if (run_dir / "px4").is_dir() else []
    write_record(run_dir, record)
    return record


def read_record(run_dir: Path) -> dict:
    """``run.json`` of a run folder ({} when it has none: a folder of an older version)."""
    path = Path(run_dir) / RECORD
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def write_record(run_dir: Path, record: dict) -> None:
    """Replace ``run.json`` atomically (a crash never leaves half a record)."""
    path = Path(run_dir) / RECORD
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    tmp.replace(path)


def source_checkout() -> dict | None:
    """``{"sha", "dirty"}`` of the git checkout swarmctl runs from; None for an installed package
    (or without git)."""
    import swarmctl

    root = Path(swarmctl.__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return {"sha": sha, "dirty": bool(dirty), "checkout": str(root)}


def _versions() -> dict[str, str]:
    out = {}
    for name in VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _named_files(cfg: SwarmConfig) -> dict[str, dict]:
    """The gains and model files the config names, as found (:meth:`SwarmConfig.find_file`)."""
    out = {}
    gains = cfg.control.leader.gains
    if isinstance(gains, str):
        out["control.leader.gains"] = _file(cfg.find_file(gains, "control.leader.gains"))
    model = cfg.control.dmrac.nominal_model
    if isinstance(model, str) and model:
        out["control.dmrac.nominal_model"] = _file(cfg.find_file(model, "control.dmrac.nominal_model"))
    return out


def _file(path: Path) -> dict:
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        digest = None
    return {"path": str(path.resolve()), "sha256": digest}


def _utc(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))
