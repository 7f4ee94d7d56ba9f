# The cell as it really is (only planecal simulate reads this file; a real cell has no such file).
# Two faces of a fixture and a step block on the table: Z is the table, Z2 the block's top face
# 150 mm above it (the gauge), X and Y two walls of the fixture. Millimetres, in the frame of
# the URDF link 'world'.
planes:
  X: {normal: [1, 0, 0], offset: 500.0}
  Y: {normal: [0, 1, 0], offset: 100.0}
  Z: {normal: [0, 0, 1], offset: 0.0}
  Z2: {normal: [0, 0, 1], offset: 150.0}
gauges:
  - {planes: [Z, Z2], distance: 150.0}
