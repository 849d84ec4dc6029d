#!/usr/bin/env bash
# The wheel as a new user meets it (issue 12). Builds the shipped wheel (scripts/wheel.py: abi3,
# baseline x86-64 plus an x86-64-v3 build taken at import on CPUs that run it), installs it into
# a fresh venv WITHOUT the rl extra and runs it from a temp folder outside the checkout: the
# leaderboard, `taps paper`, gym.make, the one-line error of `taps train`, a scan for machine
# paths, and one trajectory hash from the wheel's two builds and the editable build.
# Then it adds the rl extra and trains for 2048 steps. Prints the venv sizes and the time from
# `pip install` of the wheel to the first leaderboard row.
#
#   tests/wheel_smoke.sh            (needs .venv from `make setup`; called by .ci/run)
#   WHEEL=dist/x.whl tests/wheel_smoke.sh   reuses a built wheel
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
PY="$ROOT/.venv/bin/python"
# Agents of the core-install leaderboard; add ppo once the shipped policies carry policy.onnx.
CORE_AGENTS="passive,lqr,mpc,ppo"  # ppo runs through its ONNX export (no torch)
TMP="$(mktemp -d "${TMPDIR:-/tmp}/taps-wheel.XXXXXX")"
trap 'rm -rf "$TMP"' EXIT
step() { printf '\n== %s\n' "$*"; }
fail() { echo "wheel_smoke: FAIL: $*" >&2; exit 1; }

step "build the wheel"
if [[ -z "${WHEEL:-}" ]]; then
    WHEEL="$("$PY" "$ROOT/scripts/wheel.py" --out "$TMP/dist" | tail -n 1)"
fi
echo "$WHEEL ($(du -h "$WHEEL" | cut -f1))"
case "$(basename "$WHEEL")" in *abi3*) ;; *) fail "the wheel is not abi3: $WHEEL" ;; esac
"$PY" - "$WHEEL" <<'EOF' || fail "package data missing from the wheel"
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
need = ["taps_gym/data/suites/paper.toml", "taps_gym/data/suites/smoke.toml", "taps_gym/data/rl/ppo.yml",
        "taps_gym/data/policies/ppo/model.zip", "taps_gym/data/policies/ppo/config.json", "taps_gym/deploy/taps.dbc",
        "taps_gym/_core.abi3.so", "taps_gym/_v3/_core.abi3.so"]
missing = [n for n in need if n not in names]
print("wheel holds the package data" if not missing else f"missing: {missing}")
sys.exit(1 if missing else 0)
EOF

step "fresh venv, core install (no extras)"
python3 -m venv "$TMP/venv"
V="$TMP/venv/bin"
"$V/python" -m pip install -q --upgrade pip
mkdir -p "$TMP/run"
cd "$TMP/run"   # outside the checkout from here on
t0=$(date +%s.%N)
"$V/pip" install -q "$WHEEL"
t_installed=$(date +%s.%N)
step "taps leaderboard --suite smoke --agents $CORE_AGENTS"
"$V/taps" leaderboard --suite smoke --agents "$CORE_AGENTS" --seeds 2 --out lb >lb.log 2>&1 &
lb_pid=$!
while kill -0 "$lb_pid" 2>/dev/null && [[ ! -s lb/leaderboard.csv || $(wc -l <lb/leaderboard.csv) -lt 2 ]]; do sleep 0.2; done
t_row=$(date +%s.%N)
wait "$lb_pid" || { cat lb.log; fail "taps leaderboard"; }
tail -n 8 lb.log
"$V/python" -c "import json; d = json.load(open('lb/leaderboard.json')); assert d['complete'] and d['provenance']['suite_path'] == 'suites/smoke.toml', d['provenance']"
awk -v a="$t0" -v b="$t_installed" -v c="$t_row" 'BEGIN { printf "pip install of the wheel: %.1f s; to the first leaderboard row: %.1f s\n", b - a, c - a }'
"$V/python" -c "import importlib.util as u, sys; bad = [m for m in ('torch', 'stable_baselines3', 'can') if u.find_spec(m)]; sys.exit(f'core install pulled {bad}' if bad else 0)"
echo "core venv: $(du -sh "$TMP/venv" | cut -f1)"

step "taps paper --quick"
"$V/taps" paper --quick --out paper >paper.log 2>&1 || { cat paper.log; fail "taps paper"; }
tail -n 1 paper.log
[[ -s paper/paper-reproduction.md ]] || fail "taps paper wrote no paper-reproduction.md"

step "gym.make"
"$V/python" -c "import gymnasium as gym, taps_gym; env = gym.make('taps_gym/FullCar-v0'); env.reset(seed=0); print('gym.make ok', env.observation_space.shape)"

step "taps train without the rl extra: one line, exit 2"
set +e
"$V/taps" train --algo ppo --suite smoke --timesteps 2048 >train.log 2>&1
rc=$?
set -e
cat train.log
[[ $rc -eq 2 ]] || fail "taps train without the rl extra exited $rc (want 2)"
[[ $(wc -l <train.log) -eq 1 ]] && grep -q "needs the rl extra: pip install 'taps-gym\[rl\]'" train.log \
    || fail "taps train without the rl extra did not give the one-line error"

step "no machine paths in the installed package data and the results"
DATA="$("$V/python" -c "import taps_gym.registry as r; print(r.data_dir())")"
"$V/python" "$ROOT/tests/path_scan.py" "$DATA" lb --needle "$ROOT" --needle "$TMP" --needle "$HOME"

step "bit-identical results: the wheel's baseline and x86-64-v3 builds and the checkout's editable build"
"$V/python" -c "import taps_gym, taps_gym._native as n; print('wheel runs', taps_gym.CORE_BUILD); assert taps_gym.CORE_BUILD == ('x86-64-v3' if n.cpu_has_v3() else 'baseline')"
TAPS_CORE=baseline "$V/python" -c "import taps_gym; assert taps_gym.CORE_BUILD == 'baseline', taps_gym.CORE_BUILD"
h_fast="$("$V/python" "$ROOT/tests/trajectory_hash.py")"
h_base="$(TAPS_CORE=baseline "$V/python" "$ROOT/tests/trajectory_hash.py")"
h_local="$("$PY" "$ROOT/tests/trajectory_hash.py")"
echo "wheel, default  $h_fast"
echo "wheel, baseline $h_base"
echo "editable        $h_local"
[[ "$h_fast" == "$h_base" && "$h_base" == "$h_local" ]] || fail "the builds give different trajectories"

step "add the rl extra, taps train --algo ppo --suite smoke --timesteps 2048"
# uv (from make setup) resolves the same extra from the same index; it links torch's CUDA wheels
# from its cache where pip would unpack 4 GB again. The core install above stays on pip.
"$ROOT/.venv/bin/uv" pip install -q --python "$V/python" "$WHEEL[rl]"
echo "venv with rl: $(du -sh "$TMP/venv" | cut -f1)"
"$V/taps" train --algo ppo --suite smoke --timesteps 2048 --out run --quiet >train.log 2>&1 || { cat train.log; fail "taps train"; }
tail -n 1 train.log
[[ -s run/model.zip ]] || fail "taps train wrote no model.zip"
"$V/python" -c "import json; d = json.load(open('run/config.json')); assert d['suite_path'] == 'suites/smoke.toml' and d['hyperparameter_file'] == 'rl/ppo.yml', d"
"$V/python" "$ROOT/tests/path_scan.py" run/config.json --needle "$ROOT" --needle "$TMP" --needle "$HOME"
echo "wheel_smoke: OK"
