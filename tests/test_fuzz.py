"""The fuzz targets of bench/bench_fuzz.py, a few hundred derandomized inputs each: zero undocumented outcomes."""

from __future__ import annotations

import logging

import pytest

from fuzz_targets import TARGETS, run_target


@pytest.mark.parametrize("name", list(TARGETS))
def test_fuzz_target_has_no_undocumented_outcome(name, caplog):
    caplog.set_level(logging.CRITICAL)
    counts = run_target(name, 300, derandomize=True)
    assert sum(counts.values()) >= 250
    assert not {k: n for k, n in counts.items() if k.startswith("UNDOCUMENTED")}, counts
