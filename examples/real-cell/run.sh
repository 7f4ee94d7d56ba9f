#!/usr/bin/env bash
# The real-cell workflow of docs/real-robot.md on this folder's recording, end to end.
# PLANECAL may name another command (the test runs the checkout's with its interpreter).
set -euo pipefail
cd "$(dirname "$0")"
PLANECAL=${PLANECAL:-planecal}
OUT=${OUT:-out}
mkdir -p "$OUT"

# 1. the robot: the chain world -> flange of the URDF, the probe 120 mm along the flange's z
$PLANECAL import-urdf arm.urdf --base world --tip flange --tool 0,0,0.12 -o "$OUT/robot.yaml"
# 2. the touches: the joint state at each probe trigger of the ROS 2 bag, its plane announced
#    on /probe/plane (touches_from_ros.py does this for the same recording exported to CSV)
$PLANECAL touches-from-bag session --joints /joint_states --trigger /probe/trigger \
    --label-topic /probe/plane --robot "$OUT/robot.yaml" -o "$OUT/touches.csv"
# 3. what these touches can identify, before calibrating
$PLANECAL identifiability "$OUT/robot.yaml" "$OUT/touches.csv" --planes planes.yaml
# 4. calibrate: the calibrated robot file and a report with held-out errors
$PLANECAL calibrate "$OUT/robot.yaml" "$OUT/touches.csv" --planes planes.yaml -o "$OUT/calibrated.yaml" \
    --report "$OUT/report"
# 5. the calibrated tip positions of the touches, rows matched by stamp and plane
$PLANECAL predict "$OUT/calibrated.yaml" "$OUT/touches.csv" -o "$OUT/positions.csv"
# 6. back to the robot's own formats: a corrected URDF and the corrections as JSON
$PLANECAL export "$OUT/calibrated.yaml" --urdf arm.urdf -o "$OUT/calibrated.urdf"
$PLANECAL export "$OUT/calibrated.yaml" --urdf arm.urdf --format json -o "$OUT/corrections.json"
