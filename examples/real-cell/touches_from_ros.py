"""touches.csv from a recording exported to CSV: the last joint state at each probe trigger.

``planecal touches-from-bag`` reads a ROS 1 or ROS 2 bag itself; this is for a recording that
is not a bag (a controller's own log) or that reached you as CSV.
joint_states.csv: one row per /joint_states message (``stamp`` in seconds, one column per joint,
positions in radians, the joint names as columns);
triggers.csv: one row per probe trigger (``stamp``, ``plane``: which plane was being probed).
Usage: python touches_from_ros.py joint_states.csv triggers.csv touches.csv
"""

import sys

import pandas as pd

MAX_AGE = 0.005  # s: a joint state older than this at the trigger is too stale to use

states, triggers, out = sys.argv[1:4]
joints = pd.read_csv(states).sort_values("stamp")
fired = pd.read_csv(triggers).sort_values("stamp")
# the last joint state at or before each trigger (the probe latches on the rising edge)
touches = pd.merge_asof(fired, joints, on="stamp", direction="backward", tolerance=MAX_AGE)
stale = touches[joints.columns.drop("stamp")].isna().any(axis=1)
if stale.any():
    sys.exit(
        f"{int(stale.sum())} trigger(s) have no joint state within {MAX_AGE} s, first at stamp "
        f"{touches.stamp[stale].iloc[0]}: record /joint_states faster or check the clocks"
    )
with open(out, "w") as handle:
    handle.write(
        "# angle_unit: rad\n"
    )  # ROS joint_states are radians (and metres for prismatic joints)
    touches.to_csv(handle, index=False)
print(f"wrote {out}: {len(touches)} touches on planes {', '.join(touches.plane.unique())}")
