#!/usr/bin/env bash
# Mutation testing of the pure core with mutmut 3, outside the default suite (docs/testing.md).
#
#   bash scripts/mutation.sh                 # every module below
#   bash scripts/mutation.sh failsafe report # some of them
#   JOBS=2 LANES=2 MUTATION_DIR=/tmp/mut bash scripts/mutation.sh
#
# Each module is mutated alone, in its own scratch copy of src/ and tests/ (under $MUTATION_DIR,
# default .mutation/, git-ignored), against only its own fast tests; mutmut runs per mutant only the
# tests that reach the mutated function. Prints killed / survived / no tests / timeout per module and
# the score killed / (all run), and writes $MUTATION_DIR/scores.md and each module's survivors to
# $MUTATION_DIR/<module>/survived.txt (inspect one with `cd $MUTATION_DIR/<module> && mutmut show NAME`).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT=${MUTATION_DIR:-$ROOT/.mutation}
JOBS=${JOBS:-$(nproc)}    # mutant processes in all
LANES=${LANES:-2}         # modules mutated at the same time
export HYPOTHESIS_PROFILE=mutation  # tests/conftest.py: derandomized, no timing health checks
# mutmut runs the tests in this Python, and some tests start swarmctl in a subprocess: both must be
# the environment swarmctl is installed in (a mutmut of another Python fails at its first step there)
if ! python -c "import swarmctl" >/dev/null 2>&1; then
  echo "scripts/mutation.sh: $(command -v python) cannot import swarmctl: activate the venv it is installed in" \
       "(pip install -e '.[mutation]')" >&2
  exit 2
fi
python -c "import mutmut" >/dev/null 2>&1 || python -m pip install -q -e '.[mutation]'

# name | source file | its fast tests | mutant-name globs (empty: the whole file) | pytest -k (empty: all)
# Longest first (the last whole-list run's times), so that the lanes below end close together.
# Tests that run the CLI in a subprocess are left out (-k): the subprocess imports the unmutated package.
# natnet leaves out its two hypothesis fuzz tests (never crash): 1.3 s of every mutant's 1.6 s; what
# only they caught has its own test now (docs/testing.md). They still run in the default suite.
NOCLI="not test_check_cli and not test_check_exits"
MODULES=(
  "config|src/swarmctl/config.py|tests/test_config.py tests/test_config_bounds.py tests/test_config_types.py tests/test_config_rules.py|swarmctl.config.xǁ_Loaderǁvalue* swarmctl.config.x__check_swarm* swarmctl.config.x__check_start_inside_projection*|$NOCLI"
  "dmrac|src/swarmctl/control/dmrac.py|tests/test_dmrac.py||"
  "plant|src/swarmctl/sim/plant.py|tests/test_plant.py||"
  "tuning|src/swarmctl/control/tuning.py|tests/test_tuning.py||"
  "natnet|src/swarmctl/mocap/natnet.py|tests/test_natnet.py||not never_crash"
  "mocap_frames|src/swarmctl/mocap/frames.py|tests/test_mocap_frames.py||"
  "graph|src/swarmctl/graph.py|tests/test_graph.py tests/test_config.py||$NOCLI"
  "pid|src/swarmctl/control/pid.py|tests/test_pid.py||"
  "reference|src/swarmctl/control/reference.py|tests/test_reference.py||"
  "report|src/swarmctl/report.py|tests/test_report.py|swarmctl.report.x_step_metrics* swarmctl.report.x__rms* swarmctl.report.x__halves* swarmctl.report.x_flew_whole_profile*|"
  "bus_schema|src/swarmctl/bus/schema.py|tests/test_bus_schema.py||"
  "horizontal|src/swarmctl/control/horizontal.py|tests/test_horizontal.py||"
  "followers|src/swarmctl/control/followers.py|tests/test_followers.py||"
  "peer_bus_seq|src/swarmctl/bus/peer_bus.py|tests/test_peer_bus_seq.py|swarmctl.bus.peer_bus.xǁPeerBusǁ_on_state* swarmctl.bus.peer_bus.xǁPeerBusǁ_on_status*|"
  "auth_replay|src/swarmctl/bus/auth.py|tests/test_peer_bus_seq.py tests/test_bus_auth.py|swarmctl.bus.auth.xǁReplayGuardǁ*|"
  "thrust|src/swarmctl/control/thrust.py|tests/test_thrust.py||"
  "estimator|src/swarmctl/control/estimator.py|tests/test_estimator.py||"
  "failsafe|src/swarmctl/failsafe.py|tests/test_failsafe.py||"
  "agent_core|src/swarmctl/agent/core.py|tests/test_agent_core.py tests/test_agent_tick.py tests/test_agent_failsafes.py tests/test_fastsim.py tests/test_fastsim_roles.py||"
  "agent_policies|src/swarmctl/agent/policies.py|tests/test_agent_core.py tests/test_agent_tick.py tests/test_agent_failsafes.py tests/test_fastsim.py tests/test_fastsim_roles.py||"
  "go|src/swarmctl/go.py|tests/test_go.py|swarmctl.go.x_go_when_ready* swarmctl.go.x_modes_of*|"
)

# One module: its scratch copy, its mutmut run, its line of the table in $dir/score.tsv.
mutate_module() {
  local name=$1 src=$2 tests=$3 glob=$4 kexpr=$5 t existing dir start secs
  existing=""
  for t in $tests; do [[ -f $t ]] && existing+="\"$t\", "; done
  if [[ -z $existing ]]; then echo "== $name: none of $tests exists, skipped"; return; fi
  dir="$OUT/$name"
  rm -rf "$dir" && mkdir -p "$dir"
  cp -r src tests "$dir"/
  find "$dir" -name __pycache__ -prune -exec rm -rf {} +
  # the project's pyproject (pytest settings) plus this module's [tool.mutmut]
  { sed '/^\[tool.mutmut\]/,$d' pyproject.toml
    printf '\n[tool.mutmut]\nsource_paths = ["src/"]\nonly_mutate = ["%s"]\n' "$src"
    printf 'pytest_add_cli_args_test_selection = [%s]\n' "${existing%, }"
    if [[ -n $kexpr ]]; then
      printf 'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q", "-k", "%s"]\n' "$kexpr"
    else
      printf 'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q"]\n'
    fi
  } > "$dir/pyproject.toml"
  # pytest's tmp_path dirs of this module's runs, apart: mutmut ends each mutant's test process with
  # os._exit, so its tmp dir stays locked (for 3 days) and every later mutant's pytest scanned all of
  # them at exit -- 0.47 s of a config mutant's 1.5 s after 7,000 mutants in /tmp/pytest-of-<user>
  mkdir -p "$dir/tmp"
  export PYTEST_DEBUG_TEMPROOT="$dir/tmp"
  start=$(date +%s)
  echo "== $name: $src against ${existing%, }"
  # shellcheck disable=SC2086
  (set -f; cd "$dir" && python -m mutmut run --max-children "$children" $glob > run.log 2>&1) || { echo "   mutmut failed, see $dir/run.log"; tail -5 "$dir/run.log"; return; }
  (cd "$dir" && python -m mutmut results --all true > results.txt 2>&1)
  secs=$(( $(date +%s) - start ))
  python3 - "$dir/results.txt" "$name" "$glob" "$secs" "$dir/score.tsv" "$dir/survived.txt" <<'PY'
import fnmatch, sys
path, name, glob, secs, tsv, surv = sys.argv[1:]
counts, survivors = {}, []
for line in open(path, encoding="utf-8"):
    if ": " not in line:
        continue
    mutant, status = (s.strip() for s in line.rsplit(": ", 1))
    if glob and not any(fnmatch.fnmatch(mutant, g) for g in glob.split()):
        continue
    counts[status] = counts.get(status, 0) + 1
    if status == "survived":
        survivors.append(mutant)
killed, survived = counts.get("killed", 0), counts.get("survived", 0)
timeout, no_tests = counts.get("timeout", 0), counts.get("no tests", 0)
ran = killed + survived + timeout + no_tests  # a mutant no test reaches is not killed
score = 100.0 * (killed + timeout) / ran if ran else float("nan")
print(f"   {name}: killed {killed}, timeout {timeout}, survived {survived}, no tests {no_tests}, "
      f"other {sum(counts.values()) - ran} -> {score:.1f} % in {secs} s")
open(tsv, "w").write(f"{name}\t{killed}\t{timeout}\t{survived}\t{no_tests}\t{score:.1f}\t{secs}\n")
open(surv, "w").write("".join(m + "\n" for m in survivors))
PY
}

mkdir -p "$OUT"
# LANES modules at a time, each with JOBS / LANES mutant processes: a module's serial phases
# (mutant generation, the stats and clean-test runs: 15-30 s each, one core) then overlap another
# module's mutants. The longest modules come first in MODULES, so the lanes end close together.
children=$(( JOBS / LANES > 0 ? JOBS / LANES : 1 ))
# the lanes are background jobs, which a non-interactive shell leaves running on Ctrl-C: stop the
# whole process group (the lanes, their mutmut runs and its forked test processes) with the script
trap 'trap - INT TERM; echo "scripts/mutation.sh: stopped" >&2; kill 0' INT TERM
selected=()
for entry in "${MODULES[@]}"; do
  IFS='|' read -r name src tests glob kexpr <<<"$entry"
  if [[ $# -gt 0 && " $* " != *" $name "* ]]; then continue; fi
  selected+=("$entry")
  while (( $(jobs -rp | wc -l) >= LANES )); do wait -n || true; done
  mutate_module "$name" "$src" "$tests" "$glob" "$kexpr" &
done
wait
: > "$OUT/scores.tsv"
for entry in "${selected[@]}"; do
  IFS='|' read -r name _ <<<"$entry"
  [[ -f $OUT/$name/score.tsv ]] && cat "$OUT/$name/score.tsv" >> "$OUT/scores.tsv"
done

{ echo "| module | killed | timeout | survived | no tests | score % | time s |"
  echo "|---|---|---|---|---|---|---|"
  awk -F'\t' '{printf "| %s | %s | %s | %s | %s | %s | %s |\n", $1, $2, $3, $4, $5, $6, $7}' "$OUT/scores.tsv"
} > "$OUT/scores.md"
cat "$OUT/scores.md"
