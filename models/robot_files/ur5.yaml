# Universal Robots UR5, standard DH (manufacturer's table), with a 150 mm probe offset.
name: ur5
convention: dh
length_unit: mm
angle_unit: deg
links:
  - {a: 0.0,     d: 89.159, alpha: 90.0,  theta: 0.0, limits: [-180.0, 180.0]}
  - {a: -425.0,  d: 0.0,    alpha: 0.0,   theta: 0.0, limits: [-180.0, 0.0]}
  - {a: -392.25, d: 0.0,    alpha: 0.0,   theta: 0.0, limits: [-160.0, 160.0]}
  - {a: 0.0,     d: 109.15, alpha: 90.0,  theta: 0.0, limits: [-180.0, 180.0]}
  - {a: 0.0,     d: 94.65,  alpha: -90.0, theta: 0.0, limits: [-180.0, 180.0]}
  - {a: 0.0,     d: 82.3,   alpha: 0.0,   theta: 0.0, limits: [-180.0, 180.0]}
tool: {x: 20.0, y: 0.0, z: 150.0}
