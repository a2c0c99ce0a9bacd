"""``swarmctl init [DIR]``: a self-contained starting config to edit.

Copies a shipped config (``three_chain.yaml`` unless ``--from`` names another) into ``DIR``
(default: the current folder) together with the shipped models and gains it may name, in
``DIR/models/``. The copy names its model and gains relative to itself, so the ``swarmctl tune``
line it prints (the model the config's gains were tuned from: ``paper_vz.yaml``, or
``sih_vz.yaml`` for the SITL configs) rewrites exactly the gains the config flies with, and the
folder can be moved anywhere. Nothing is overwritten: an existing file stops the command (exit 2)
before anything is written.
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
import sys
from pathlib import Path

import yaml

from swarmctl.config import SHIPPED_CONFIGS, SHIPPED_MODELS, load_swarm, resolve_config_path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``swarmctl init``."""
    parser.add_argument("dir", nargs="?", default=".", metavar="DIR", help="folder to write into (default .)")
    parser.add_argument("--from", dest="source", default="three_chain.yaml", metavar="NAME",
                        help="shipped config to start from (default three_chain.yaml; "
                        f"choices: {', '.join(sorted(p.name for p in SHIPPED_CONFIGS.glob('*.yaml')))})")


def planned_copies(source: Path, dest: Path) -> list[tuple[Path, Path]]:
    """(from, to) pairs: the config into ``dest``, every shipped model into ``dest/models``."""
    pairs = [(source, dest / source.name)]
    pairs += [(m, dest / "models" / m.name) for m in sorted(SHIPPED_MODELS.glob("*.yaml"))]
    return pairs


def run(args: argparse.Namespace) -> int:
    """Write the starting config; 0 on success, 2 when a file exists or the source is unknown."""
    source = resolve_config_path(args.source)
    dest = Path(args.dir)
    pairs = planned_copies(source, dest)
    taken = [str(to) for _, to in pairs if to.exists()]
    if taken:
        print(f"swarmctl init: {', '.join(taken)} already exist(s): nothing written (choose another DIR)",
              file=sys.stderr)
        return 2
    (dest / "models").mkdir(parents=True, exist_ok=True)
    for src, to in pairs:
        shutil.copyfile(src, to)
    cfg = load_swarm(dest / source.name)  # the copy resolves on its own (its models are beside it)
    model = dest / "models" / tuned_from(cfg)
    print(f"wrote {dest / source.name} and {len(pairs) - 1} models in {dest / 'models'}\n"
          f"  fly it:     swarmctl fly --graph {dest / source.name}\n"
          f"  re-tune it: swarmctl tune --model {model} --config {dest / source.name}")
    return 0


def tuned_from(cfg) -> str:
    """The file name of the model the config's leader gains were tuned from (their provenance),
    else of its followers' nominal model, else the paper's (``paper_vz.yaml``): re-tuning from
    another airframe's model would silently replace the gains with that airframe's."""
    gains = cfg.control.leader.gains
    if isinstance(gains, str):
        with contextlib.suppress(OSError, yaml.YAMLError, AttributeError, TypeError):
            model = (yaml.safe_load(cfg.find_file(gains, "control.leader.gains").read_text()) or {}) \
                .get("provenance", {}).get("model")
            if isinstance(model, str) and model:
                return Path(model).name
    nominal = cfg.control.dmrac.nominal_model
    return Path(nominal).name if isinstance(nominal, str) and nominal else "paper_vz.yaml"
