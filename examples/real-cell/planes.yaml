# What the calibration is told about the cell: the planes' orientations (the fixture is square to
# the robot's base within a degree or so; leave a normal out if it is not) and the step block's
# height, which fixes the length scale. The offsets are unknown and identified with the robot.
planes:
  X: {normal: [1, 0, 0]}
  Y: {normal: [0, 1, 0]}
  Z: {normal: [0, 0, 1]}
  Z2: {normal: [0, 0, 1]}
gauges:
  - {planes: [Z, Z2], distance: 150.0}
