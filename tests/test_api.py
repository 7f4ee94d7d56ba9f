"""The public API at ``planecal``: the README's example, end to end on simulated files."""

import numpy as np

import planecal
from planecal.models.simulate import paper_spec, simulate


def test_readme_example_calibrates_and_predicts(tmp_path):
    data = simulate(paper_spec(gauge=True, encoder_noise=1e-5, seed=3))
    paths = data.write(tmp_path)
    robot = planecal.load_robot(paths["robot.yaml"])
    planes = planecal.load_planes(paths["planes.yaml"])
    touches = planecal.load_touches(paths["touches.csv"], robot, planes)
    calibration = planecal.calibrate(robot, planes, touches, solver="lm")
    assert calibration.result.ok
    q = data.test_q
    before = np.abs(planecal.predict(robot, q) - planecal.predict(data.actual, q)).max()
    # identified up to the unobservable directions (d1, d2/d3 split): compare plane flatness instead
    tips = planecal.predict(calibration.result.robot, touches.q)
    flat = max(np.ptp(tips[touches.labels == k] @ np.eye(3)[i]) for i, k in enumerate("XYZ"))
    assert before > 1.0 and flat < 0.2
    assert planecal.predict(robot, q[0]).shape == (1, 3)
