#!/usr/bin/env bash
# The project's test command (the README and .ci/run both run exactly this).
# Installs what the suite needs beyond pip when it is missing (Debian's mosquitto for the
# broker tests), then runs the whole suite. pytest's exit 5 (no tests collected) is a failure.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then
  echo "scripts/test.sh: mosquitto missing, installing Debian's package" >&2
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mosquitto
fi
ruff check src tests bench
set +e
python -m pytest "$@"
rc=$?
set -e
if [ "$rc" -eq 5 ]; then
  echo "scripts/test.sh: pytest collected no tests: failing" >&2
  exit 1
fi
exit "$rc"
