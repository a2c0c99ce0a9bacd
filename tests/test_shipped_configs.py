"""The shipped configs live in the package: bare names, copies anywhere, ``swarmctl init``, the
resolved copy a run folder keeps, and ``configs/`` at the top of a checkout."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest
import yaml

from swarm_configs import swarmctl
from swarmctl.config import (
    SHIPPED_CONFIGS,
    SHIPPED_MODELS,
    ConfigError,
    TransferFunction,
    load_swarm,
    resolved_config,
)

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p.name for p in SHIPPED_CONFIGS.glob("*.yaml"))


def test_shipped_configs_are_inside_the_package():
    import swarmctl

    assert SHIPPED_CONFIGS.parent == Path(swarmctl.__file__).resolve().parent
    assert {"three_chain.yaml", "three_chain_sitl.yaml"} <= set(SHIPPED)
    assert (SHIPPED_MODELS / "paper_vz.yaml").is_file() and (SHIPPED_MODELS / "paper_vz_gains.yaml").is_file()


@pytest.mark.skipif(not (ROOT / "pyproject.toml").exists(), reason="not a source checkout")
def test_configs_at_the_top_of_the_checkout_is_the_shipped_folder():
    assert (ROOT / "configs").resolve() == SHIPPED_CONFIGS


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_config_copied_anywhere_finds_its_model_and_gains(tmp_path, name):
    copy = tmp_path / "elsewhere" / name
    copy.parent.mkdir()
    copy.write_text((SHIPPED_CONFIGS / name).read_text())
    cfg, shipped = load_swarm(copy), load_swarm(name)
    assert cfg.leader_gains() == shipped.leader_gains()
    assert cfg.nominal_model() == shipped.nominal_model()


def test_a_file_next_to_the_config_wins_over_the_shipped_one(tmp_path):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "paper_vz_gains.yaml").write_text("kp: 1.0\nki: 2.0\nkd: 0.01\ntau_f_s: 0.03\n")
    copy = tmp_path / "three_chain.yaml"
    copy.write_text((SHIPPED_CONFIGS / "three_chain.yaml").read_text())
    assert load_swarm(copy).leader_gains().tau_f_s == 0.03


def test_a_missing_gains_file_names_every_place_looked_at(tmp_path):
    copy = tmp_path / "c.yaml"
    copy.write_text((SHIPPED_CONFIGS / "three_chain.yaml").read_text().replace(
        "models/paper_vz_gains.yaml", "models/mine.yaml"))
    with pytest.raises(ConfigError) as info:
        load_swarm(copy)
    text = str(info.value)
    assert text.startswith(f"{copy}: control.leader.gains: gains file 'models/mine.yaml' not found next to the "
                           f"config ({tmp_path / 'models' / 'mine.yaml'}) nor among the shipped models")


@pytest.mark.parametrize("name", SHIPPED)
def test_the_resolved_config_flies_the_same_from_any_folder(tmp_path, name):
    cfg = load_swarm(name)
    raw = resolved_config(cfg)
    assert isinstance(raw["control"]["leader"]["gains"], dict)
    path = tmp_path / "run" / "config.yaml"
    path.parent.mkdir()
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    again = load_swarm(path)
    assert resolved_config(again) == raw
    assert dataclasses.replace(again, path="").drones == cfg.drones
    if cfg.control.dmrac.nominal_model:
        assert isinstance(again.control.dmrac.nominal_model, TransferFunction)
    assert again.nominal_model() == cfg.nominal_model()


def test_inline_nominal_model_is_checked(tmp_path):
    raw = resolved_config(load_swarm("three_chain.yaml"))
    raw["control"]["dmrac"]["nominal_model"] = {"num": [1.0], "den": [1.0, "fast", 3.0]}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=r"control\.dmrac\.nominal_model\.den: expected a non-empty list"):
        load_swarm(path)
    raw["control"]["dmrac"]["nominal_model"] = {"num": [1.0], "den": [1.0, 3.0]}
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match="expected a second-order model"):
        load_swarm(path)


def test_init_writes_a_self_contained_config_and_refuses_to_overwrite(tmp_path):
    dest = tmp_path / "lab"
    p = swarmctl("init", str(dest), "--from", "three_chain_sitl.yaml", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    # issue 33: the re-tune hint names the SIH model its gains came from, not the paper's airframe
    assert f"swarmctl tune --model {dest / 'models' / 'sih_vz.yaml'} --config" in p.stdout, p.stdout
    assert (dest / "three_chain_sitl.yaml").is_file() and (dest / "models" / "sih_vz_gains.yaml").is_file()
    cfg = load_swarm(dest / "three_chain_sitl.yaml")
    assert cfg.find_file("models/sih_vz_gains.yaml", "k") == dest / "models" / "sih_vz_gains.yaml"
    p = swarmctl("init", str(dest), "--from", "three_chain_sitl.yaml", cwd=tmp_path)
    assert p.returncode == 2 and "already exist" in p.stderr and "Traceback" not in p.stderr
    p = swarmctl("init", str(tmp_path / "mock"), cwd=tmp_path)
    assert f"swarmctl tune --model {tmp_path / 'mock' / 'models' / 'paper_vz.yaml'} --config" in p.stdout


def test_docs_link_no_file_outside_the_project():
    """Every relative path a document names in backticks or a link exists in the project (the
    measurement notes kept beside the project are not part of it)."""
    docs = [ROOT / "README.md", ROOT / "sitl" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    if not (ROOT / "docs").is_dir():
        pytest.skip("not a source checkout")
    bad = []
    for doc in docs:
        text = doc.read_text()
        for target in re.findall(r"\]\(([^)#\s]+)", text):
            if "://" not in target and not (doc.parent / target).exists():
                bad.append(f"{doc.name}: link {target}")
        for name in re.findall(r"(?<![\w.])(/(?:work|home|root)/[^\s`)]+)", text):
            bad.append(f"{doc.name}: names {name}, a path on one machine")
        for name in re.findall(r"`(notes/[^`\s]+)`", text):
            bad.append(f"{doc.name}: names {name}, which is not in the project")
        for name in re.findall(r"(?<![\w/.-])((?:docs|configs|sitl|scripts|bench|tests|src)/[\w./*-]*[\w*])", text):
            if not (ROOT / name).exists() and not glob_exists(name):
                bad.append(f"{doc.name}: names {name}, which does not exist")
    assert not bad, bad


def glob_exists(name: str) -> bool:
    """``tests/test_sitl*.py``-like names: at least one match."""
    return "*" in name and any(ROOT.glob(name))
