# PUMA 560 in Craig's modified DH (row i holds alpha_{i-1}, a_{i-1}, d_i, theta_i), Craig's
# table (a3 = +20.32 mm), with the paper's probe as a tool offset in the last frame.  The joint
# offsets theta3 = theta6 = 180 deg make its joint readings those of puma560-paper: the same
# readings put the probe at the same place relative to the arm (the base frames differ by a
# rigid motion: Craig's sits at the shoulder).
name: puma560-craig
convention: mdh
length_unit: mm
angle_unit: deg
links:
  - {a: 0.0,    d: 0.0,    alpha: 0.0,   theta: 0.0, limits: [-160.0, 160.0]}
  - {a: 0.0,    d: 0.0,    alpha: -90.0, theta: 0.0, limits: [-225.0, 45.0]}
  - {a: 431.8,  d: 149.09, alpha: 0.0,   theta: 180.0, limits: [-45.0, 225.0]}
  - {a: 20.32,  d: 433.07, alpha: -90.0, theta: 0.0, limits: [-110.0, 170.0]}
  - {a: 0.0,    d: 0.0,    alpha: 90.0,  theta: 0.0, limits: [-100.0, 100.0]}
  - {a: 0.0,    d: 0.0,    alpha: -90.0, theta: 180.0, limits: [-266.0, 266.0]}
tool: {x: 5.0, y: 0.0, z: 358.59}
