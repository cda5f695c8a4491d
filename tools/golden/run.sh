#!/usr/bin/env bash
# Runs a fixed set of commands with one binary and lists a sha256 of every
# file they write (run.json and logs excepted: they hold times and paths).
# Two binaries that should not change outputs give the same list (use the
# same OUT for both: some files hold their paths):
#   tools/golden/run.sh BIN_BEFORE /tmp/gw > /tmp/g0.sha
#   tools/golden/run.sh BIN_AFTER  /tmp/gw > /tmp/g1.sha && diff /tmp/g0.sha /tmp/g1.sha
# GOLDEN_FULL=1 adds the committed gait2392 runs and campaign (minutes each).
set -euo pipefail
BIN=$(realpath "$1"); OUT=$2
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
SHARED=${MUSCLESPACE_SHARED:-$ROOT/../shared}
rm -rf "$OUT"; mkdir -p "$OUT"
cd "$ROOT"
q() { "$BIN" --progress none "$@" >>"$OUT/log.txt" 2>&1 || echo "exit $? : $*" >>"$OUT/exits.txt"; }

cat >"$OUT/two_term.toml" <<T
[inputs]
builtin = "gait10dof18musc_walk"
[sampling]
seed = 3
samples_per_frame = 2000
radius = 0.1
tilt = { effort = 30.0, joint_load = { knee_r = 3.0 } }
[joint_load]
joints = ["knee_r"]
[reduce]
joints = ["knee_r"]
[output]
store_samples = true
T
cat >"$OUT/stop.toml" <<T
[inputs]
builtin = "gait10dof18musc_walk"
[frames]
stride = 4
[sampling]
seed = 5
samples_per_frame = 8000
walk = "coordinate-hit-and-run"
stop = { ess_bulk = 100, ess_tail = 100, rhat = 1.05, first_round = 1000 }
warm_start = { segment_frames = 5 }
[output]
store_samples = true
T
cat >"$OUT/cal.toml" <<T
[inputs]
builtin = "gait10dof18musc_walk"
[sampling]
seed = 1
samples_per_frame = 1000
T

q example --out "$OUT/example"
q run "$OUT/two_term.toml" --out "$OUT/two_term"
q reduce "$OUT/two_term/samples.mcap" --out "$OUT/two_term_reduce" --joint knee_r
q run "$OUT/stop.toml" --out "$OUT/stop"
q reduce "$OUT/stop/samples.mcap" --out "$OUT/stop_reduce"
q calibrate --joint knee_r --simulate 30 --simulate-gamma 3 --simulate-seed 11 "$OUT/cal.toml" --out "$OUT/refs"
q calibrate --joint knee_r --betas 10,30 --gammas 0,3 --refine 1 --fit-window 0.6:1.235 \
  --measured "$OUT/refs/simulated_knee_r_cal_beta30_gamma3_seed11.csv" "$OUT/cal.toml" --out "$OUT/cal"
if [ -d "$SHARED/fixtures" ]; then
  q solve configs/gait2392_joint_load_right.toml --out "$OUT/joint_load_right"
  q campaign plan configs/campaigns/fixtures.toml --out "$OUT/campaign"
  q campaign run "$OUT/campaign"
fi
if [ "${GOLDEN_FULL:-0}" = 1 ]; then
  q run configs/gait2392_right_leg_sampling.toml --out "$OUT/gait2392_sampling"
  q run configs/gait2392_right_leg_two_term.toml --out "$OUT/two_term_g30"
  q campaign plan configs/campaigns/gait2392_tilt.toml --out "$OUT/gait2392_tilt"
  q campaign run "$OUT/gait2392_tilt"
fi
cd "$OUT"
touch exits.txt
find . -type f ! -name run.json ! -name 'log.txt' ! -name '*.log' ! -path '*/logs/*' ! -name '*.lock' \
  ! -name 'shard.json' ! -name 'records.csv' ! -name DONE ! -name estimate.json \
  ! -path '*/results/summary.*' -print0 | sort -z | xargs -0 sha256sum
# Each campaign's summary without its timing columns (wall_s, core_s).
for c in campaign gait2392_tilt; do
  [ -f $c/results/summary.csv ] && cut -d, -f1-8 $c/results/summary.csv | sha256sum | sed "s|-\$|$c summary.csv without times|"
done
true
