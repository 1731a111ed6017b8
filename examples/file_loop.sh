#!/usr/bin/env bash
# Training through files, as on a cell whose robot is driven by its own tools:
# flexpath writes command files, the robot runs them and logs its encoders (and, for the
# measured runs, a laser tracker logs the TCP), flexpath imports the logs and learns.
# Here `flexpath simulate --commands` plays the cell; on a real cell replace those lines
# by running the commands on the robot and exporting its logs.
#
#   bash examples/file_loop.sh [WORK_DIR] [ROUNDS]      (about 8 s per round)
set -euo pipefail
WORK=${1:-flexpath-files}
ROUNDS=${2:-2}
FP=${FLEXPATH:-flexpath}
CELL="--robot kr6 --seed 11"          # the robot of the cell (the twin, seed 11)
mkdir -p "$WORK" && cd "$WORK"

# 1. tracker calibration: static poses, the tracker's frame and clock against the robot's
$FP export --standard --path calibration --out cal.csv --force
$FP simulate --commands cal.csv $CELL --out-joints cal_joints.csv --out-tracker cal_tracker.csv --force
$FP calibrate --tracker cal_tracker.csv --joints cal_joints.csv --commands cal.csv --out tracker.toml --force

# 2. the one measured run: standard controller + excitation, encoders and tracker
$FP export --standard --path reference --excitation --out c0.csv --force
$FP simulate --commands c0.csv $CELL --out-joints j0.csv --out-tracker t0.csv --force
$FP import --commands c0.csv --joints j0.csv --tracker t0.csv --calibration tracker.toml --out run0.h5 --force
$FP train --records run0.h5 --mode external --calibration tracker.toml --out ctrl1.json --force
records="run0.h5"

# 3. encoder-only rounds: run the new controller, import, learn again from all runs
for i in $(seq 1 "$ROUNDS"); do
  $FP export --controller "ctrl$i.json" --path reference --out "c$i.csv" --force
  $FP simulate --commands "c$i.csv" $CELL --out-joints "j$i.csv" --force
  $FP import --commands "c$i.csv" --joints "j$i.csv" --out "run$i.h5" --force
  records="$records run$i.h5"
  $FP train --records $records --mode external --calibration tracker.toml --out "ctrl$((i + 1)).json" --force
done

# 4. how good is the last controller (on the twin; on a cell: one more measured run)
$FP evaluate --controller "ctrl$((ROUNDS + 1)).json" --robot kr6 --path reference --seed 5
