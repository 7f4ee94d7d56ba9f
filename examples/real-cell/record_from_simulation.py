"""How this example's recording was made (a stand-in for a real cell): ``planecal simulate``
probes cell.yaml with the arm plus induced errors, and each touch becomes what a ROS 2 cell
records, written as the bag ``session/`` (sqlite3 storage) with the pure-Python ``rosbags``:

- ``/joint_states`` (sensor_msgs/JointState): the arm driver's joint states at 1 kHz, its joints
  in the driver's order (not the URDF's), over the last millimetre of each approach and the
  start of the retract (only there, to keep the bag small); and, on the same topic from its own
  node, the tool changer's lock;
- ``/probe/trigger`` (std_msgs/Header): the probe interface's trigger, stamped at the contact on
  the driver's clock and received a millisecond later;
- ``/probe/plane`` (std_msgs/String): the plane being probed, published before its first touch.

The arm's joint states and the triggers are also exported to ``joint_states.csv`` and
``triggers.csv`` (what ``touches_from_ros.py`` reads, for a recording that is not a bag).
Usage: python record_from_simulation.py [PLANECAL [FOLDER]]  (the command that runs planecal,
default ``planecal``; where to write, default this folder)
"""

import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

HERE = Path(__file__).resolve().parent
NS = 10**9
MS = 10**6
START = 1_718_000_000 * NS  # the recording's first second, on the cell's clock (ns since 1970)
RATE = 1 * MS  # the driver's joint-state period
STATES = range(-4, 3)  # the joint states around each touch, in periods from the contact
LATENCY = {"joints": MS * 3 // 10, "trigger": MS, "changer": MS // 2}  # stamp -> bag's receipt
SPEED = 0.01  # rad/s: each joint's approach speed (rms), a few mm/s at the probe


def simulate(planecal: list[str], folder: Path) -> pd.DataFrame:
    """The simulated touches (plane, one column per joint, radians) of the arm with errors."""
    commands = [
        ["import-urdf", HERE / "arm.urdf", "--base", "world", "--tip", "flange"]
        + ["--tool", "0,0,0.12", "-o", folder / "nominal.yaml"],
        ["simulate", folder / "nominal.yaml", "--planes", HERE / "cell.yaml", "--touches", "15"]
        + ["--test-touches", "0", "--noise", "1e-5", "--seed", "7", "-o", folder],
    ]
    for args in commands:
        subprocess.run(planecal + [str(a) for a in args], check=True, stdout=subprocess.DEVNULL)
    return pd.read_csv(folder / "touches.csv", comment="#")


def recording(touches: pd.DataFrame, rng) -> dict:
    """The recording's streams, stamps in integer ns: the arm's joint states (stamps, positions
    (m, n) in the touches' column order), the triggers (stamps, planes), the tool changer's
    stamps and the plane announcements (receive times, planes).  Each touch's reading is the
    arm's position at its trigger: the arm approaches it at constant velocity and retracts from
    it at a tenth of that."""
    joints = touches.columns.drop("plane")
    stamps, positions, fired, changer = [], [], [], []
    for k, row in enumerate(touches.itertuples(index=False)):
        trigger = START + (10 + 4 * k) * NS + int(rng.integers(0, MS))
        velocity = rng.normal(0, SPEED, len(joints))  # rad/s, toward the plane
        grid = trigger - trigger % RATE + RATE * np.array(STATES)  # the driver's 1 kHz ticks
        dt = (grid - trigger) / NS
        q = np.asarray(row[1:], float) + np.where(dt < 0, 1.0, -0.1)[:, None] * (
            velocity * dt[:, None]
        )
        stamps.extend(grid)
        positions.extend(q)
        fired.append((trigger, row.plane))
        changer.append(grid[0] - 3 * MS // 2)
    planes = [(fired[k][0] - NS, plane) for k, plane in enumerate(touches.plane)]
    announced = [(t, p) for k, (t, p) in enumerate(planes) if k == 0 or planes[k - 1][1] != p]
    return {
        "joints": list(joints),
        "states": (np.array(stamps, dtype=np.int64), np.array(positions)),
        "triggers": fired,
        "changer": changer,
        "planes": announced,
    }


def write_bag(path: Path, streams: dict) -> None:
    """The recording as a ROS 2 bag, messages in the order the bag received them."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    joints = streams["joints"]
    driver = sorted(joints)  # the driver's own order
    order = [joints.index(name) for name in driver]

    def header(ns, frame=""):
        stamp = types["builtin_interfaces/msg/Time"](sec=int(ns) // NS, nanosec=int(ns) % NS)
        return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def joint_state(ns, names, position):
        return types["sensor_msgs/msg/JointState"](
            header=header(ns),
            name=names,
            position=np.asarray(position, float),
            velocity=np.zeros(0),
            effort=np.zeros(0),
        )

    messages = []  # (received, topic, message)
    for stamp, q in zip(*streams["states"], strict=True):
        message = joint_state(stamp, driver, q[order])
        messages.append((stamp + LATENCY["joints"], "/joint_states", message))
    for stamp in streams["changer"]:
        message = joint_state(stamp, ["tool_changer_lock"], [0.0])
        messages.append((stamp + LATENCY["changer"], "/joint_states", message))
    for stamp, _ in streams["triggers"]:
        messages.append((stamp + LATENCY["trigger"], "/probe/trigger", header(stamp, "probe")))
    for received, plane in streams["planes"]:
        messages.append((received, "/probe/plane", types["std_msgs/msg/String"](data=plane)))
    messages.sort(key=lambda m: m[0])
    if path.exists():
        shutil.rmtree(path)
    with Writer(path, version=9) as writer:
        connections = {
            topic: writer.add_connection(topic, msgtype, typestore=store)
            for topic, msgtype in [
                ("/joint_states", "sensor_msgs/msg/JointState"),
                ("/probe/trigger", "std_msgs/msg/Header"),
                ("/probe/plane", "std_msgs/msg/String"),
            ]
        }
        for received, topic, message in messages:
            data = store.serialize_cdr(message, message.__msgtype__)
            writer.write(connections[topic], int(received), data)


def seconds(ns) -> str:
    """Integer ns as seconds to the nanosecond, exactly."""
    return f"{int(ns) // NS}.{int(ns) % NS:09d}"


def write_csvs(folder: Path, streams: dict) -> None:
    """The arm's joint states and the triggers as CSV, stamps in seconds."""
    stamps, q = streams["states"]
    states = pd.DataFrame(q, columns=streams["joints"])
    states.insert(0, "stamp", [seconds(t) for t in stamps])
    states.to_csv(folder / "joint_states.csv", index=False)
    fired = pd.DataFrame(
        [(seconds(t), plane) for t, plane in streams["triggers"]], columns=["stamp", "plane"]
    )
    fired.to_csv(folder / "triggers.csv", index=False)


if __name__ == "__main__":
    planecal = shlex.split(sys.argv[1]) if len(sys.argv) > 1 else ["planecal"]
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else HERE
    with tempfile.TemporaryDirectory() as sim:
        touches = simulate(planecal, Path(sim))
    streams = recording(touches, np.random.default_rng(7))
    out.mkdir(parents=True, exist_ok=True)
    write_bag(out / "session", streams)
    write_csvs(out, streams)
