#!/usr/bin/env bash
# The project's test command (the README's second command; .ci/run runs the README's two commands).
# Installs what the suite needs when it is missing: the package with its [test] extra (pytest,
# hypothesis, ruff...) into the active Python, and Debian's mosquitto for the broker tests; then
# runs ruff, mypy on the pure layers and the whole suite. pytest's exit 5 (no tests collected) is a failure.
#
# The suite runs on 2 pytest-xdist workers: its flights are real time and mostly wait, but four
# at once saturate 2 cores and their quality checks fail (docs/performance.md). SWARMCTL_TEST_WORKERS
# overrides the count (1: one worker, the tests one at a time; 0: in this process, no xdist, for
# --pdb); arguments are passed on to pytest (a later -n wins). Ports, brokers and folders are per
# test; tests/conftest.py says how the work is split.
#
# Every test is bounded (pyproject.toml's timeout, tests/run_guard.py): a hung test fails at its
# bound, or its watchdog ends the worker 20 s later and xdist replaces it -- the run goes on. With
# 0 workers there is no worker to replace: the watchdog ends the run (docs/testing.md).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! python -c "import swarmctl, pytest, pytest_asyncio, pytest_timeout, xdist, pytest_rerunfailures, hypothesis, uvloop" >/dev/null 2>&1 \
    || ! python -m ruff --version >/dev/null 2>&1 || ! python -m mypy --version >/dev/null 2>&1; then
  echo "scripts/test.sh: installing swarmctl with its test extra (pip install -e '.[test]')" >&2
  python -m pip install --quiet -e '.[test]'
fi
if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then
  echo "scripts/test.sh: mosquitto missing, installing Debian's package" >&2
  if ! command -v apt-get >/dev/null 2>&1; then
    echo "scripts/test.sh: no apt-get here: install mosquitto (>= 2.0) with your package manager" >&2
    exit 1
  fi
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mosquitto
fi
python -m ruff check src tests bench
python -m mypy  # the pure layers' types: [tool.mypy] in pyproject.toml
set +e
workers="${SWARMCTL_TEST_WORKERS:-2}"  # 4 saturate 2 cores: flight checks fail (docs/performance.md)
if [ "$workers" -gt 0 ]; then
  python -m pytest -n "$workers" --dist loadgroup "$@"
else
  python -m pytest "$@"
fi
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "scripts/test.sh: pytest collected no tests: failing" >&2
  exit 1
fi
exit "$rc"
