"""The model file: a vertical-velocity model YAML (``configs/models/paper_vz.yaml``'s format), read
and validated. Domain code: the config (``control.dmrac.nominal_model``), ``swarmctl tune`` and
``swarmctl identify`` share it.
"""

from __future__ import annotations

import math
from pathlib import Path

import yaml

from swarmctl.control.tuning import METHODS

__all__ = ["DESIGN_KEYS", "DESIGN_METHOD_KEY", "ModelFileError", "load_model"]

#: numeric design key -> (default, unit) ; keys of the ``design:`` mapping of a model file.
#: ``None``: ``w1_rps`` and ``w2_rps`` default to ``2 w_c_rps`` (the paper's 10 for 5 rad/s).
DESIGN_KEYS: dict[str, tuple[float | None, str]] = {
    "w1_rps": (None, "rad/s"),
    "w2_rps": (None, "rad/s"),
    "w_c_rps": (5.0, "rad/s"),
    "a": (0.1, "-"),
    "b": (4.0, "-"),
    "tau_f_s": (0.022, "s"),
}
#: the non-numeric design key: ``paper`` (eq. 28 as printed) or ``crossover`` (|R G(j w_c)| = 1).
DESIGN_METHOD_KEY = "method"


class ModelFileError(Exception):
    """A model file problem; the message names the file and the key."""


def _number(raw: dict, key: str, path: str, where: str, default=None) -> float:
    if key not in raw:
        if default is not None:
            return float(default)
        raise ModelFileError(f"{path}: missing key '{where}{key}'")
    value = raw[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ModelFileError(f"{path}: key '{where}{key}' must be a finite number, got {value!r}")
    return float(value)


def _poly(raw: dict, key: str, path: str) -> list[float]:
    if key not in raw:
        raise ModelFileError(f"{path}: missing key '{key}'")
    value = raw[key]
    if not isinstance(value, list) or not value or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in value):
        raise ModelFileError(f"{path}: key '{key}' must be a non-empty list of numbers "
                             f"(highest power first), got {value!r}")
    return [float(v) for v in value]


def load_model(path: str | Path) -> dict:
    """Read and validate a model YAML.

    Returns
    -------
    dict
        ``name``, ``num``, ``den``, ``delay_s`` and ``design`` (all of :data:`DESIGN_KEYS`, and
        ``method``).

    Raises
    ------
    ModelFileError
        Missing file, invalid YAML, missing or malformed key (message names file and key).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as err:
        raise ModelFileError(f"{path}: cannot read model file ({err.strerror or err})") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ModelFileError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(raw, dict):
        raise ModelFileError(f"{path}: expected a mapping at the top level")
    known = {"name", "description", "input", "output", "num", "den", "delay_s", "design", "provenance"}
    for key in raw:
        if key not in known:
            raise ModelFileError(f"{path}: unknown key '{key}' (known: {', '.join(sorted(known))})")
    if not isinstance(raw.get("provenance", {}), dict):
        raise ModelFileError(f"{path}: key 'provenance' must be a mapping")
    num, den = _poly(raw, "num", str(path)), _poly(raw, "den", str(path))
    if den[0] == 0.0:
        raise ModelFileError(f"{path}: key 'den' must have a non-zero leading coefficient")
    if len(num) > len(den):
        raise ModelFileError(f"{path}: key 'num' has a higher degree than 'den' (improper model)")
    delay = _number(raw, "delay_s", str(path), "", default=0.0)
    if delay < 0:
        raise ModelFileError(f"{path}: key 'delay_s' must be >= 0, got {delay}")
    design_raw = raw.get("design", {}) or {}
    if not isinstance(design_raw, dict):
        raise ModelFileError(f"{path}: key 'design' must be a mapping")
    for key in design_raw:
        if key not in DESIGN_KEYS and key != DESIGN_METHOD_KEY:
            raise ModelFileError(f"{path}: unknown key 'design.{key}' "
                                 f"(known: {', '.join([*DESIGN_KEYS, DESIGN_METHOD_KEY])})")
    design: dict = {}
    for key, (default, _unit) in DESIGN_KEYS.items():
        if default is None and key not in design_raw:
            continue  # w1/w2: filled from w_c below
        value = _number(design_raw, key, str(path), "design.", default=default)
        if key != "tau_f_s" and value <= 0:
            raise ModelFileError(f"{path}: key 'design.{key}' must be > 0, got {value}")
        if key == "tau_f_s" and value < 0:
            raise ModelFileError(f"{path}: key 'design.tau_f_s' must be >= 0, got {value}")
        design[key] = value
    for key in ("w1_rps", "w2_rps"):
        design.setdefault(key, 2.0 * design["w_c_rps"])
    method = design_raw.get(DESIGN_METHOD_KEY, "paper")
    if method not in METHODS:
        raise ModelFileError(f"{path}: key 'design.{DESIGN_METHOD_KEY}' must be one of {', '.join(METHODS)}, "
                             f"got {method!r}")
    design[DESIGN_METHOD_KEY] = method
    design = {k: design[k] for k in (*DESIGN_KEYS, DESIGN_METHOD_KEY)}
    name = str(raw.get("name") or p.stem)
    return {"name": name, "num": num, "den": den, "delay_s": delay, "design": design}


