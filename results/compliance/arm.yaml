name: panda_like
convention: dh
length_unit: mm
angle_unit: rad
links:
- {joint: panda_joint1, a: 0.0, d: 333.0, alpha: 1.57079632679, theta: 3.141592653589793, limits: [-2.8973, 2.8973], mass: 4.970684, com: [-3.8749999999999996, -175.00000000001017, 2.0809999991430974]}
- {joint: panda_joint2, a: 0.0, d: -1.5473220798063723e-09, alpha: 1.57079632679, theta: 3.141592653589793, limits: [-1.7628, 1.7628], mass: 0.0, com: [0.0, 0.0, 0.0]}
- {joint: panda_joint3, a: 82.5, d: 316.0, alpha: 1.57079632679, theta: 0.0, limits: [-2.8973, 2.8973], mass: 0.0, com: [0.0, 0.0, 0.0]}
- {joint: panda_joint4, a: 82.5, d: -1.880290122296351e-09, alpha: 1.57079632679, theta: 3.141592653589793, limits: [-3.0718, -0.0698], mass: 0.0, com: [0.0, 0.0, 0.0]}
- {joint: panda_joint5, a: 0.0, d: 383.9999999999999, alpha: 1.57079632679, theta: 3.141592653589793, limits: [-2.8973, 2.8973], mass: 0.0, com: [0.0, 0.0, 0.0]}
- {joint: panda_joint6, a: 88.0, d: 0.0, alpha: 1.57079632679, theta: 0.0, limits: [-0.0175, 3.7525], mass: 0.0, com: [0.0, 0.0, 0.0]}
- {joint: panda_joint7, a: 0.0, d: 0.0, alpha: 0.0, theta: 0.0, limits: [-2.8973, 2.8973], mass: 0.735522, com: [10.517000000000037, -4.252000000000025, 61.597000000000065]}
tool: {x: 0.0, y: 0.0, z: 210.40000000000003, roll: 0.0, pitch: 0.0, yaw: 0.0}
payload: 1.0
urdf:
  file: /work/main/tests/data/panda_like.urdf
  base_link: panda_link0
  tip_link: panda_link8
  probe: [0.0, 0.0, 0.1034]
  kinematics:
    panda_joint1: d7f64ded.3a9e7a52.5f4e8497
    panda_joint2: 606a2316.b4198dc9.5f4e8497
    panda_joint3: 7f3fde28.ec6276e5.5f4e8497
    panda_joint4: bf602ca4.14ba5644.5f4e8497
    panda_joint5: abc755ef.edf21269.5f4e8497
    panda_joint6: ecc05c50.927bfb7b.5f4e8497
    panda_joint7: a0cbac81.5d9247f3.5f4e8497
    panda_joint8: 39e62104.9b83088b.e3b0c442
