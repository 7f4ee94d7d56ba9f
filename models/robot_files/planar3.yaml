# A small planar 3R arm (all joint axes parallel to base z) for fast tests.
name: planar3
convention: dh
length_unit: mm
angle_unit: deg
links:
  - {a: 400.0, d: 0.0, alpha: 0.0, theta: 0.0, limits: [-150.0, 150.0]}
  - {a: 300.0, d: 0.0, alpha: 0.0, theta: 0.0, limits: [-150.0, 150.0]}
  - {a: 150.0, d: 0.0, alpha: 0.0, theta: 0.0, limits: [-150.0, 150.0]}
