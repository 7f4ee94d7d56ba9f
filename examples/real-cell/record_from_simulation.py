"""How this example's recording was made (a stand-in for a real cell): ``planecal simulate`` probes
cell.yaml with the arm plus induced errors, and each touch becomes a ROS-shaped recording, the
arm's joint states at 1 kHz along the last millimetres of the approach and a probe trigger.
Usage: python record_from_simulation.py PLANECAL  (the command that runs planecal)"""

import shlex
import subprocess
import sys

import numpy as np
import pandas as pd

planecal = shlex.split(sys.argv[1]) if len(sys.argv) > 1 else ["planecal"]
run = [
    [
        "import-urdf",
        "arm.urdf",
        "--base",
        "world",
        "--tip",
        "flange",
        "--tool",
        "0,0,0.12",
        "-o",
        "sim/nominal.yaml",
    ],
    [
        "simulate",
        "sim/nominal.yaml",
        "--planes",
        "cell.yaml",
        "--touches",
        "15",
        "--test-touches",
        "0",
        "--noise",
        "1e-5",
        "--seed",
        "7",
        "-o",
        "sim",
    ],
]
for args in run:
    subprocess.run(planecal + args, check=True)
touches = pd.read_csv("sim/touches.csv", comment="#")
joints = touches.columns.drop("plane")
rng = np.random.default_rng(7)
states, fired = [], []
for k, row in touches.iterrows():
    t0 = 10.0 + 4.0 * k + rng.uniform(0, 1e-3)
    drift = rng.normal(0, 2e-4, len(joints))  # the approach: joints still moving before the trigger
    for s in range(-4, 3):
        q = row[joints].to_numpy(float) + drift * min(s, 0) + (drift * -0.1 * s if s > 0 else 0)
        states.append([round(t0 + s * 1e-3, 6), *q])
    fired.append([round(t0 + 2e-4, 6), row.plane])
pd.DataFrame(states, columns=["stamp", *joints]).to_csv("joint_states.csv", index=False)
pd.DataFrame(fired, columns=["stamp", "plane"]).to_csv("triggers.csv", index=False)
