#!/usr/bin/env bash
# The file loop of examples/file_loop.sh with the joint log as a KUKA.Trace export (DIAdem:
# trace.dat + trace.r64, actual and commanded axis positions): what a KRC writes when its own
# program runs the command file and KUKA.Trace records the axes. The tracker export stays CSV.
# Here `flexpath simulate --commands … --out-trace DIR` plays the cell; on a real cell copy the
# trace's .dat and .r64 files into DIR instead.
#
#   bash examples/file_loop_trace.sh [WORK_DIR] [ROUNDS]      (about 8 s per round)
set -euo pipefail
WORK=${1:-flexpath-trace}
ROUNDS=${2:-2}
FP=${FLEXPATH:-flexpath}
CELL="--robot kr6 --seed 11"          # the robot of the cell (the twin, seed 11)
mkdir -p "$WORK" && cd "$WORK"

# 1. tracker calibration: static poses, the trace's clock against the tracker's
$FP export --standard --path calibration --out cal.csv --force
$FP simulate --commands cal.csv $CELL --out-trace cal_trace --out-tracker cal_tracker.csv --force
$FP calibrate --tracker cal_tracker.csv --joints cal_trace/trace.dat --out tracker.toml --force

# 2. the one measured run: standard controller + excitation, trace and tracker
$FP export --standard --path reference --excitation --out c0.csv --force
$FP simulate --commands c0.csv $CELL --out-trace trace0 --out-tracker t0.csv --force
$FP import --commands c0.csv --joints trace0/trace.dat --tracker t0.csv --calibration tracker.toml --out run0.h5 --force
$FP train --records run0.h5 --mode external --calibration tracker.toml --out ctrl1.json --force
records="run0.h5"

# 3. trace-only rounds: run the new controller, import its trace, learn again from all runs
for i in $(seq 1 "$ROUNDS"); do
  $FP export --controller "ctrl$i.json" --path reference --out "c$i.csv" --force
  $FP simulate --commands "c$i.csv" $CELL --out-trace "trace$i" --force
  $FP import --commands "c$i.csv" --joints "trace$i/trace.dat" --out "run$i.h5" --force
  records="$records run$i.h5"
  $FP train --records $records --mode external --calibration tracker.toml --out "ctrl$((i + 1)).json" --force
done

# 4. how good is the last controller (on the twin; on a cell: one more measured run)
$FP evaluate --controller "ctrl$((ROUNDS + 1)).json" --robot kr6 --path reference --seed 5
