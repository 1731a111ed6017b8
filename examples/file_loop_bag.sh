#!/usr/bin/env bash
# The file loop of examples/file_loop.sh on a ROS 2 cell: every run is a bag (MCAP) with
# sensor_msgs/JointState on /joint_states and, for the measured runs, the tracker's
# geometry_msgs/PointStamped on /tracker/point in the tracker's own frame and clock.
# Here `flexpath simulate --commands … --out-bag DIR` plays the cell; on a real cell record the
# run with `ros2 bag record /joint_states /tracker/point -o DIR` instead.
#
#   bash examples/file_loop_bag.sh [WORK_DIR] [ROUNDS]      (about 8 s per round)
set -euo pipefail
WORK=${1:-flexpath-bag}
ROUNDS=${2:-2}
FP=${FLEXPATH:-flexpath}
CELL="--robot kr6 --seed 11"          # the robot of the cell (the twin, seed 11)
TRACKER=/tracker/point
mkdir -p "$WORK" && cd "$WORK"

# 1. tracker calibration: static poses, one bag with joints and tracker
$FP export --standard --path calibration --out cal.csv --force
$FP simulate --commands cal.csv $CELL --out-bag cal_bag --bag-tracker-topic $TRACKER --force
$FP calibrate --bag cal_bag --joints-topic /joint_states --tracker-topic $TRACKER --out tracker.toml --force

# 2. the one measured run: standard controller + excitation, joints and tracker in one bag
$FP export --standard --path reference --excitation --out c0.csv --force
$FP simulate --commands c0.csv $CELL --out-bag bag0 --bag-tracker-topic $TRACKER --force
$FP import --commands c0.csv --bag bag0 --joints-topic /joint_states --tracker-topic $TRACKER \
    --calibration tracker.toml --out run0.h5 --force
$FP train --records run0.h5 --mode external --calibration tracker.toml --out ctrl1.json --force
records="run0.h5"

# 3. joints-only rounds: run the new controller, import its bag, learn again from all runs
for i in $(seq 1 "$ROUNDS"); do
  $FP export --controller "ctrl$i.json" --path reference --out "c$i.csv" --force
  $FP simulate --commands "c$i.csv" $CELL --out-bag "bag$i" --force
  $FP import --commands "c$i.csv" --bag "bag$i" --joints-topic /joint_states --out "run$i.h5" --force
  records="$records run$i.h5"
  $FP train --records $records --mode external --calibration tracker.toml --out "ctrl$((i + 1)).json" --force
done

# 4. how good is the last controller (on the twin; on a cell: one more measured run)
$FP evaluate --controller "ctrl$((ROUNDS + 1)).json" --robot kr6 --path reference --seed 5
