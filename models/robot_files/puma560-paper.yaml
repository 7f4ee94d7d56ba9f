# PUMA 560 as in Zhong & Lewis (1995), Table 1 (OCR corrected), standard DH.
# The probe (TOOL x = 5 mm, z = 302.34 mm) is folded into link 6: a6 = 5, d6 = 56.25 + 302.34.
name: puma560-paper
convention: dh
length_unit: mm
angle_unit: deg
links:
  - {a: 0.0,    d: 0.0,    alpha: -90.0, theta: 0.0, limits: [-160.0, 160.0]}
  - {a: 431.8,  d: 149.09, alpha: 0.0,   theta: 0.0, limits: [-225.0, 45.0]}
  - {a: -20.32, d: 0.0,    alpha: 90.0,  theta: 0.0, limits: [-45.0, 225.0]}
  - {a: 0.0,    d: 433.07, alpha: -90.0, theta: 0.0, limits: [-110.0, 170.0]}
  - {a: 0.0,    d: 0.0,    alpha: 90.0,  theta: 0.0, limits: [-100.0, 100.0]}
  - {a: 5.0,    d: 358.59, alpha: 0.0,   theta: 0.0, limits: [-266.0, 266.0]}
