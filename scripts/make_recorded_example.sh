#!/usr/bin/env bash
# Writes datasets/recorded-cell: two trials of the paper cell's participant A
# (10 regular, 11 irregular with a close pass) as a cell records them, by
# `coworker simulate --record` (worker, sensor_msgs/JointState at 125 Hz,
# /tf), with its manifest and cell file: the example `coworker audit` reads.
#
# Usage: scripts/make_recorded_example.sh [PATH_TO_COWORKER]
set -euo pipefail
B=${1:-target/release/coworker}
T=target/recorded-example
rm -rf "$T"
"$B" learn datasets/paper-cell --participant A --learner paper --out "$T/models" >/dev/null
"$B" simulate --model "$T/models/A/model_trial_09.json" --dataset datasets/paper-cell \
  --trials 10,11 --avoidance predicted --record-hz 125 --out "$T/sim" >/dev/null || test $? -eq 3
D=datasets/recorded-cell
rm -rf "$D"
mkdir -p "$D/A"
cp "$T/sim/predicted_w100/manifest.toml" "$T/sim/predicted_w100/cell.toml" "$D/"
cp -r "$T/sim/predicted_w100/A/"*.record "$D/A/"
echo "wrote $D ($(du -sh "$D" | cut -f1))"
