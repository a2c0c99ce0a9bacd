#!/usr/bin/env bash
# The whole suite N times in a row, and every test that failed in any run, with its count
# (docs/testing.md, "flakiness"). Outside the default suite: it takes N x the suite's time.
#
#   bash scripts/repeat_suite.sh 10                   # 10 runs of bash scripts/test.sh
#   REPEAT_DIR=/tmp/rep bash scripts/repeat_suite.sh 5 -k fly   # pytest arguments after N
#
# Each run's JUnit XML, its output and the load average at its start and end go to $REPEAT_DIR
# (default .repeat/, git-ignored), and every flight's summary.json to summaries/run-N/ there. A run
# that fails keeps its whole pytest folder (tmp-N/: the failed flights' logs and CSVs), and so does
# one that passed only after flying a starved test again (tests/conftest.py); a run that passes has it
# removed, unless REPEAT_KEEP=1 (about 40 MB a run). The summary also counts, per test, the runs that
# flew it again, and scripts/repeat_metrics.py what every test's flights achieved (the followers' sync
# RMS, the neighbour-state delay, holds; also in $REPEAT_DIR/metrics.md). A run that fails does not
# stop the next one. Exit 0 only if every run passed.
set -uo pipefail
cd "$(dirname "$0")/.."
runs=${1:?usage: bash scripts/repeat_suite.sh N [pytest arguments]}
shift
OUT=${REPEAT_DIR:-$PWD/.repeat}
mkdir -p "$OUT"
failed_runs=0
for i in $(seq 1 "$runs"); do
  start=$(date +%s)
  load0=$(cut -d' ' -f1-3 /proc/loadavg)
  tmp="$OUT/tmp-$i"
  bash scripts/test.sh -p no:cacheprovider --basetemp="$tmp" --junitxml="$OUT/run-$i.xml" "$@" \
    > "$OUT/run-$i.log" 2>&1
  rc=$?
  mkdir -p "$OUT/summaries/run-$i"
  find "$tmp" -name summary.json 2>/dev/null | while read -r f; do
    rel=${f#"$tmp"/}; cp "$f" "$OUT/summaries/run-$i/${rel//\//__}"
  done
  # a run that passed only after flying a starved test again keeps its folder too (the first flight's logs)
  [[ $rc -eq 0 && ${REPEAT_KEEP:-0} != 1 ]] && ! grep -q "^=* flights flown again" "$OUT/run-$i.log" && rm -rf "$tmp"
  load1=$(cut -d' ' -f1-3 /proc/loadavg)
  [[ $rc -ne 0 ]] && failed_runs=$((failed_runs + 1))
  echo "run $i/$runs: exit $rc in $(( $(date +%s) - start )) s, load average $load0 -> $load1," \
       "$(tail -1 "$OUT/run-$i.log")" | tee -a "$OUT/runs.txt"
done
python3 - "$OUT" "$runs" <<'PY'
import glob, sys
import xml.etree.ElementTree as ET
out, runs = sys.argv[1], int(sys.argv[2])
failures, seen, reruns = {}, {}, {}
for path in sorted(glob.glob(f"{out}/run-*.xml")):
    in_run = {}
    for case in ET.parse(path).getroot().iter("testcase"):
        name = f"{case.get('classname')}::{case.get('name')}"
        in_run[name] = in_run.get(name, 0) + 1
        if case.find("failure") is not None or case.find("error") is not None:
            failures[name] = failures.get(name, 0) + 1
    for name, n in in_run.items():
        seen[name] = seen.get(name, 0) + 1
        if n > 1:  # flown again: its first flight was starved of CPU (tests/conftest.py)
            reruns[name] = reruns.get(name, 0) + 1
print(f"{runs} runs, {len(seen)} tests, {sum(seen.values())} test runs; failed in some run: {len(failures)}")
for name, n in sorted(failures.items(), key=lambda kv: -kv[1]):
    print(f"  {n}/{seen[name]}  {name}")
print(f"flown again in some run (a starved first flight; each run's log lists the evidence): {len(reruns)}")
for name, n in sorted(reruns.items(), key=lambda kv: -kv[1]):
    print(f"  {n}/{seen[name]}  {name}")
PY
python3 scripts/repeat_metrics.py "$OUT" | tee "$OUT/metrics.md"  # what the flights achieved, per test
echo "$failed_runs of $runs runs failed (details: $OUT/runs.txt, $OUT/run-N.log)"
[[ $failed_runs -eq 0 ]]
