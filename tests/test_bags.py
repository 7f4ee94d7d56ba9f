"""Touches read from ROS 1 and ROS 2 bags (written here with rosbags): the joint state at each
trigger interpolated to the simulated readings, stamps and labels kept, every refusal one line
naming the bag, the topic and the stamp."""

import shlex
import subprocess
import sys
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from planecal import cli
from planecal.models.bags import BagTouches, seconds, touches_from_bag
from planecal.models.data import load_touches
from planecal.models.errors import InputError
from planecal.models.robots import load_robot
from planecal.models.simulate import SimulationSpec, simulate

NS = 10**9
NAMES = [f"q{j + 1}" for j in range(6)]
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "real-cell"
STORES = {1: get_typestore(Stores.ROS1_NOETIC), 2: get_typestore(Stores.ROS2_HUMBLE)}


def write_bag(
    path: Path, ros: int, joints=(), triggers=(), labels=(), extra=(), storage="sqlite3"
) -> Path:
    """A bag of ``joints`` ((received, stamp, names, positions) of /joint_states), ``triggers``
    ((received, stamp) of /probe, a std_msgs/Header; or (received, None, value), a Bool) and
    ``labels`` ((received, text) of /plane), times in ns; ``extra``: topics with no messages;
    ``storage``: a ROS 2 bag's, sqlite3 or mcap."""
    store = STORES[ros]
    types = store.types
    path = path.with_suffix(".bag") if ros == 1 else path

    def encode(message):
        if ros == 1:
            return store.serialize_ros1(message, message.__msgtype__)
        return store.serialize_cdr(message, message.__msgtype__)

    def header(ns):
        ns = int(ns)
        stamp = types["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)
        extra = {"seq": 0} if ros == 1 else {}
        return types["std_msgs/msg/Header"](stamp=stamp, frame_id="", **extra)

    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
    with Writer1(path) if ros == 1 else Writer2(path, version=9, storage_plugin=plugin) as writer:

        def connection(topic, msgtype):
            return writer.add_connection(topic, msgtype, typestore=store)

        for topic, msgtype in extra:
            connection(topic, msgtype)
        streams = []
        if len(joints):
            js = connection("/joint_states", "sensor_msgs/msg/JointState")
            for received, stamp, names, position in joints:
                message = types["sensor_msgs/msg/JointState"](
                    header=header(stamp),
                    name=list(names),
                    position=np.asarray(position, float),
                    velocity=np.zeros(0),
                    effort=np.zeros(0),
                )
                streams.append((received, js, message))
        if len(triggers):
            probe = connection("/probe", "std_msgs/msg/Header")
            switch = None
            for received, stamp, *value in triggers:
                if stamp is not None:
                    streams.append((received, probe, header(stamp)))
                    continue
                switch = switch or connection("/switch", "std_msgs/msg/Bool")
                streams.append((received, switch, types["std_msgs/msg/Bool"](data=value[0])))
        if len(labels):
            plane = connection("/plane", "std_msgs/msg/String")
            for received, text in labels:
                streams.append((received, plane, types["std_msgs/msg/String"](data=text)))
        for received, conn, message in sorted(streams, key=lambda s: s[0]):
            writer.write(conn, int(received), encode(message))
    return path


@pytest.fixture(scope="module")
def session():
    """Simulated touches (a PUMA 560, three planes x 5) and when each was triggered (ns)."""
    touches = simulate(SimulationSpec(touches_per_plane=5, seed=3)).touches
    rng = np.random.default_rng(11)
    times = (1_700_000_000 + 2.0 * np.arange(len(touches))) * NS
    return touches, times.astype(np.int64) + rng.integers(0, 10**6, len(touches))


def piecewise_linear(touches, times, rng, period=NS // 100):
    """Joint states 100 Hz around each touch, the arm moving at a constant velocity through the
    touch's reading (so linear interpolation is exact)."""
    states = []
    for q, t in zip(touches.q, times, strict=True):
        velocity = rng.normal(0, 0.05, q.size)  # rad/s
        first = t - t % period - 3 * period  # on the stream's 100 Hz grid
        for stamp in first + period * np.arange(7):
            states.append((stamp + 300_000, stamp, NAMES, q + velocity * (stamp - t) / NS))
    return states


def plane_labels(touches, times):
    """A label message half a second before each plane's first touch."""
    rows = touches.rows_of
    return [(int(times[rows[label][0]]) - NS // 2, label) for label in rows]


@pytest.mark.parametrize("ros, storage", [(1, "sqlite3"), (2, "sqlite3"), (2, "mcap")])
def test_bag_round_trip_reproduces_the_touches(tmp_path, session, ros, storage):
    touches, times = session
    rng = np.random.default_rng(5)
    triggers = [(int(t) + 2_000_000, int(t)) for t in times]  # received 2 ms after the edge
    bag = write_bag(
        tmp_path / "session",
        ros,
        piecewise_linear(touches, times, rng),
        triggers,
        plane_labels(touches, times),
        storage=storage,
    )
    if storage == "mcap":  # a ROS 2 bag's storage file names its directory too
        (bag,) = bag.glob("*.mcap")
    found = touches_from_bag(bag, "/joint_states", "/probe", label_topic="/plane")
    np.testing.assert_array_equal(found.touches.labels, touches.labels)
    np.testing.assert_allclose(found.touches.q, touches.q, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(found.stamps, times)
    assert found.columns == tuple(NAMES)
    # touches.csv as load_touches reads it: the same touches, the robot's degrees aside
    robot = load_robot("puma560-paper")
    found.save(tmp_path / "touches.csv")
    loaded = load_touches(tmp_path / "touches.csv", robot)
    np.testing.assert_array_equal(loaded.labels, found.touches.labels)
    np.testing.assert_array_equal(loaded.q, found.touches.q)
    stamps = [line.split(",")[0] for line in (tmp_path / "touches.csv").read_text().splitlines()]
    assert stamps[:2] == ["# angle_unit: rad", "stamp"] and stamps[2] == seconds(times[0])


def test_smooth_motion_is_interpolated_within_its_curvature(tmp_path, session):
    """Joints on a sinusoid sampled at 100 Hz: linear interpolation is off by at most
    amplitude * omega^2 * period^2 / 8 (1.2e-7 rad here)."""
    touches, times = session
    amplitude, omega, period = 0.01, 2 * np.pi * 0.5, NS // 100
    phase = np.random.default_rng(2).uniform(0, 2 * np.pi, 6)
    start, stop = int(times[0]) - NS, int(times[-1]) + NS

    def truth(t):
        return amplitude * np.sin(omega * (t - start) / NS + phase)

    states = [(t, t, NAMES, truth(t)) for t in range(start, stop, period)]
    bag = write_bag(
        tmp_path / "smooth", 2, states, [(int(t), int(t)) for t in times], [(start, "X")]
    )
    found = touches_from_bag(bag, "/joint_states", "/probe", label_topic="/plane")
    error = np.abs(found.touches.q - np.array([truth(int(t)) for t in times]))
    assert error.max() <= amplitude * omega**2 * (period / NS) ** 2 / 8


def test_header_stamps_place_triggers_unless_receive_times_are_asked(tmp_path):
    """A Header trigger is placed by its stamp, a Bool (no header) by its receive time and only
    where true; ``time='receive'`` places everything by receive time."""
    states = [(t * NS // 10, t * NS // 10 + NS // 100, ["a"], [t * 0.1]) for t in range(10, 30)]
    trig = [(int(1.55 * NS), int(1.5 * NS))]  # received 50 ms after the edge it stamps
    labels = [(NS, "X")]
    bag = write_bag(tmp_path / "h", 2, states, trig, labels)
    header = touches_from_bag(bag, "/joint_states", "/probe", label_topic="/plane")
    np.testing.assert_allclose(header.touches.q, [[1.49]])  # stamped 10 ms after receipt
    receive = touches_from_bag(bag, "/joint_states", "/probe", label_topic="/plane", time="receive")
    np.testing.assert_allclose(receive.touches.q, [[1.55]])
    assert receive.stamps.tolist() == [int(1.55 * NS)]
    switch = [(int(1.55 * NS), None, True), (int(1.75 * NS), None, False)]
    bag = write_bag(tmp_path / "b", 1, states, switch, labels)
    found = touches_from_bag(bag, "/joint_states", "/switch", label_topic="/plane")
    assert found.stamps.tolist() == [int(1.55 * NS)]
    np.testing.assert_allclose(found.touches.q, [[1.54]])


def test_labels_csv_gives_what_the_label_topic_gives(tmp_path, session):
    touches, times = session
    bag = write_bag(
        tmp_path / "s",
        2,
        piecewise_linear(touches, times, np.random.default_rng(1)),
        [(int(t), int(t)) for t in times],
        plane_labels(touches, times),
    )
    by_topic = touches_from_bag(bag, "/joint_states", "/probe", label_topic="/plane")
    rows = "".join(f"{seconds(t)},{label}\n" for t, label in plane_labels(touches, times))
    (tmp_path / "labels.csv").write_text("stamp,label\n" + rows)
    by_csv = touches_from_bag(bag, "/joint_states", "/probe", labels=tmp_path / "labels.csv")
    np.testing.assert_array_equal(by_csv.touches.labels, by_topic.touches.labels)
    np.testing.assert_array_equal(by_csv.touches.q, by_topic.touches.q)
    # one row per trigger at its own stamp (the example's triggers.csv) reads the same
    rows = "".join(f"{seconds(t)},{label}\n" for t, label in zip(times, touches.labels, strict=1))
    (tmp_path / "triggers.csv").write_text("stamp,plane\n" + rows)
    by_row = touches_from_bag(bag, "/joint_states", "/probe", labels=tmp_path / "triggers.csv")
    np.testing.assert_array_equal(by_row.touches.labels, touches.labels)
    (tmp_path / "late.csv").write_text("stamp,label\n" + rows.split("\n", 1)[1])
    with pytest.raises(InputError, match=rf"field 'labels': the trigger at {seconds(times[0])} s"):
        touches_from_bag(bag, "/joint_states", "/probe", labels=tmp_path / "late.csv")


def test_wrapped_readings_and_other_publishers(tmp_path):
    """A joint wrapped at +-pi between two states is bridged along the shorter arc and given in
    the nearer state's range; joint states may order their joints differently; a message of
    another publisher (none of the joints, positions or not) is passed over; a robot orders
    and converts the columns (a prismatic joint from metres to its millimetres)."""
    links = (
        "links:\n  - {%sa: 100, d: 0, alpha: 0, limits: [-4, 4]}\n"
        "  - {%sa: 0, d: 50, alpha: 0, type: prismatic, limits: [0, 500]}\n"
    )
    named, unnamed = tmp_path / "slider.yaml", tmp_path / "unnamed.yaml"
    named.write_text("name: slider\n" + links % ("joint: turn, ", "joint: lift, "))
    unnamed.write_text("name: unnamed\n" + links % ("", ""))
    states = [
        (NS - 1, NS - 1, ["finger"], [0.01]),
        (NS, NS, ["turn", "lift"], [np.pi - 0.01, 0.10]),
        (NS + 1, NS + 1, ["finger"], [0.02]),
        (NS + 2, NS + 2, ["brake"], []),  # a publisher of efforts only
        (NS + 10**7, NS + 10**7, ["lift", "turn"], [0.20, -np.pi + 0.03]),
        (NS + 2 * 10**7, NS + 2 * 10**7, ["finger"], [0.04]),
    ]
    quarters = [NS + k * NS // 400 for k in (1, 3)]  # a quarter and three quarters of the way
    bag = write_bag(tmp_path / "w", 2, states, [(t, t) for t in quarters], [(0, "X")])
    found = touches_from_bag(
        bag, "/joint_states", "/probe", label_topic="/plane", robot=load_robot(named)
    )
    assert found.columns == ("turn", "lift")
    np.testing.assert_allclose(
        found.touches.q, [[np.pi, 125.0], [-np.pi + 0.02, 175.0]], rtol=0, atol=1e-12
    )
    # a robot without joint names: the joints of the first joint state naming two of them, in
    # its order, the other publisher's (one joint) coming first and the order changing after
    found = touches_from_bag(
        bag, "/joint_states", "/probe", label_topic="/plane", robot=load_robot(unnamed)
    )
    assert found.columns == ("q1", "q2")
    np.testing.assert_allclose(
        found.touches.q, [[np.pi, 125.0], [-np.pi + 0.02, 175.0]], rtol=0, atol=1e-12
    )
    # unnamed, the joints of the first joint state (the finger's) are not taken for the arm's
    # while other publishers' are on the topic; named, the finger's are read on their own
    with pytest.raises(InputError) as refused:
        touches_from_bag(bag, "/joint_states", "/probe", label_topic="/plane")
    assert refused.value.field == "joints_topic" and str(refused.value).endswith(
        "the joint states on '/joint_states' come from 3 publishers, of joints finger "
        "(3 messages); lift, turn (2 messages); brake (1 message): give the joint names "
        "(`joint_names`, or a robot that names its joints)"
    )
    found = touches_from_bag(
        bag, "/joint_states", "/probe", label_topic="/plane", joint_names=["finger"], max_gap=0.1
    )
    assert found.columns == ("finger",)
    finger = [[0.02 + 0.02 * (t - NS - 1) / (2 * 10**7 - 1)] for t in quarters]
    np.testing.assert_allclose(found.touches.q, finger, rtol=0, atol=1e-15)
    with pytest.raises(InputError, match="field 'joint_names': expected joint names"):
        touches_from_bag(bag, "/joint_states", "/probe", label_topic="/plane", joint_names=[""])


def refusal_bag(tmp_path, case):
    period = NS // 100
    js = [(k * period, k * period, NAMES[:2], [0.1 * k, 0.2]) for k in range(100, 110)]
    trig, labels, extra = [(105 * period + 5, 105 * period + 5)], [(NS, "X")], ()
    if case == "before":
        trig = [(99 * period, 99 * period)]
    elif case == "after":
        trig = [(110 * period, 110 * period)]
    elif case == "gap":
        js = js[:5] + [(s + 20 * period, s + 20 * period, n, p) for s, _, n, p in js[5:]]
        trig = [(int(104.5 * period), int(104.5 * period))]
    elif case == "missing joint":
        js[3] = (js[3][0], js[3][1], ["q1"], [0.3])
    elif case == "lengths":
        js[3] = (js[3][0], js[3][1], NAMES[:2], [0.3])
    elif case == "backwards":
        js[4] = (js[4][0], js[2][1], NAMES[:2], [0.3, 0.2])
    elif case == "unset stamp":
        js[2] = (js[2][0], 0, NAMES[:2], [0.3, 0.2])
    elif case == "before label":
        labels = [(106 * period, "X")]
    elif case == "empty":
        js, trig, labels, extra = (), (), (), [("/joint_states", "sensor_msgs/msg/JointState")]
    return write_bag(tmp_path / "r", 2, js, trig, labels, extra)


REFUSALS = {
    "before": ("trigger_topic", "the trigger at 0.990000000 s (touch 1) lies before the first"),
    "after": ("trigger_topic", "the trigger at 1.100000000 s (touch 1) lies after the last"),
    "gap": ("trigger_topic", "the trigger at 1.045000000 s (touch 1) falls in a gap of the joint "),
    "missing joint": ("joints_topic", "the joint state at 1.030000000 s lacks joint(s) q2"),
    "lengths": ("joints_topic", "the joint state at 1.030000000 s names 2 joints but holds 1"),
    "backwards": ("joints_topic", "the joint state at 1.020000000 s on '/joint_states' is not"),
    "unset stamp": ("joints_topic", "the joint state received at 1.020000000 s has an unset"),
    "before label": ("label_topic", "the trigger at 1.050000005 s (touch 1) comes before the"),
    "empty": (None, "the bag holds no messages"),
}


@pytest.mark.parametrize("case", list(REFUSALS))
def test_each_refusal_is_one_line_naming_the_bag_topic_and_stamp(tmp_path, case):
    bag = refusal_bag(tmp_path, case)
    field, text = REFUSALS[case]
    with pytest.raises(InputError) as refused:
        touches_from_bag(bag, "/joint_states", "/probe", label_topic="/plane")
    message = str(refused.value)
    assert "\n" not in message and message.startswith(str(bag))
    assert refused.value.field == field and text in message


def test_topics_and_types_are_checked_listing_the_bags_topics(tmp_path):
    bag = refusal_bag(tmp_path, "fine")
    with pytest.raises(
        InputError,
        match="field 'joints_topic': no topic '/joints' in the bag; its "
        r"topics: /joint_states \(sensor_msgs/msg/JointState\), /plane \(std_msgs",
    ):
        touches_from_bag(bag, "/joints", "/probe", label_topic="/plane")
    with pytest.raises(
        InputError,
        match="field 'label_topic': topic '/probe' is of type std_msgs"
        "/msg/Header, not std_msgs/msg/String",
    ):
        touches_from_bag(bag, "/joint_states", "/probe", label_topic="/probe")
    with pytest.raises(InputError, match="neither a ROS 1 .bag file nor a ROS 2 bag directory"):
        touches_from_bag(EXAMPLE / "planes.yaml", "/j", "/p", label_topic="/l")


def test_cli_writes_touches_that_load_and_refuses_in_one_line(tmp_path, session, capsys):
    touches, times = session
    bag = write_bag(
        tmp_path / "s",
        1,
        piecewise_linear(touches, times, np.random.default_rng(4)),
        [(int(t), int(t)) for t in times],
        plane_labels(touches, times),
    )
    out = tmp_path / "touches.csv"
    argv = ["touches-from-bag", str(bag), "--joints", "/joint_states", "--trigger", "/probe"]
    assert cli.main([*argv, "--label-topic", "/plane", "--robot", "puma560-paper", "-o", out]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}: 15 touches on planes X 5, Y 5, Z 5; joints q1, q2" in printed
    span = (times[-1] - times[0]) / NS
    assert f"stamps {seconds(times[0])} to {seconds(times[-1])} s ({span:.3f} s)" in printed
    loaded = load_touches(out, load_robot("puma560-paper"))
    np.testing.assert_allclose(loaded.q, touches.q, rtol=0, atol=1e-9)
    argv[3] = "/joints"
    assert cli.main([*argv, "--label-topic", "/plane", "-o", tmp_path / "other.csv"]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "field '--joints': no topic '/joints' in the bag" in error[0]
    assert not (tmp_path / "other.csv").exists()
    assert cli.main([*argv, "--labels", bag, "-o", bag]) == 2  # checked before any work
    assert "field '--output': is the bag file" in capsys.readouterr().err
    gap = refusal_bag(tmp_path / "gap", "gap")
    argv[1:4] = [str(gap), "--joints", "/joint_states"]
    assert cli.main([*argv, "--label-topic", "/plane", "-o", tmp_path / "gap.csv"]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and f"{gap}, field '--trigger': the trigger at 1.045000000 s" in error[0]
    assert "longer than 0.1 s (--max-gap)" in error[0] and not (tmp_path / "gap.csv").exists()
    ros2 = refusal_bag(tmp_path, "fine")  # a ROS 2 bag's files, given as the directory or a file
    for given, output in [(ros2, "r.db3"), (ros2 / "r.db3", "metadata.yaml")]:
        argv = ["touches-from-bag", str(given), "--joints", "/joint_states", "--trigger", "/probe"]
        before = (ros2 / output).read_bytes()
        assert cli.main([*argv, "--label-topic", "/plane", "-o", ros2 / output]) == 2
        assert f"field '--output': is the bag file {ros2 / output}" in capsys.readouterr().err
        assert (ros2 / output).read_bytes() == before


def read_example(folder: Path):
    """The example recording's export: triggers.csv and joint_states.csv, stamps as written."""
    import pandas as pd

    triggers = pd.read_csv(folder / "triggers.csv", dtype={"stamp": str})
    states = pd.read_csv(folder / "joint_states.csv", dtype={"stamp": str})
    return triggers, states


def nanoseconds(stamps) -> np.ndarray:
    return np.array([int(Decimal(s) * NS) for s in stamps], dtype=np.int64)


def test_example_bag_holds_the_example_recording(tmp_path):
    """The example's ROS 2 bag and the same bag converted to ROS 1 (rosbags' converter) give
    the same touches: labelled and stamped as the recording's export (triggers.csv) has them,
    each joint linear between the exported joint states around its trigger, and within the
    approach's motion of the last joint state before it (what touches_from_ros.py takes).  The
    tool changer publishing on /joint_states too, unnamed joints are refused."""
    import pandas as pd
    from rosbags.convert import convert

    bag = EXAMPLE / "session"
    assert sum(f.stat().st_size for f in bag.iterdir()) < 200_000
    triggers, states = read_example(EXAMPLE)
    joints = list(states.columns.drop("stamp"))
    ros1 = tmp_path / "session.bag"
    convert(
        [bag],
        ros1,
        dst_storage="sqlite3",
        dst_version=None,
        compress=None,
        compress_mode="file",
        default_typestore=None,
        typestore=None,
        exclude_topics=[],
        include_topics=[],
        exclude_msgtypes=[],
        include_msgtypes=[],
    )
    topics = ("/joint_states", "/probe/trigger")
    found = [
        touches_from_bag(b, *topics, label_topic="/probe/plane", joint_names=joints)
        for b in (bag, ros1)
    ]
    fired, at = nanoseconds(triggers.stamp), nanoseconds(states.stamp)
    linear = np.column_stack([np.interp(fired - at[0], at - at[0], states[j]) for j in joints])
    for touches in found:
        assert isinstance(touches, BagTouches)
        assert touches.columns == tuple(joints) and len(touches.touches) == len(triggers) == 60
        np.testing.assert_array_equal(touches.touches.labels, triggers.plane)
        assert [seconds(t) for t in touches.stamps] == list(triggers.stamp)
        np.testing.assert_allclose(touches.touches.q, linear, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(found[0].touches.q, found[1].touches.q)
    latest = pd.merge_asof(
        triggers.assign(stamp=fired), states.assign(stamp=at), on="stamp", direction="backward"
    )
    step = np.abs(found[0].touches.q - latest[joints].to_numpy())
    assert 0 < step.max() < 1e-4  # rad: under a millisecond of the approach at 0.01 rad/s
    with pytest.raises(InputError) as refused:
        touches_from_bag(bag, *topics, label_topic="/probe/plane")
    assert str(refused.value).startswith(
        f"{bag}, field 'joints_topic': the joint states on '/joint_states' come from 2 "
        "publishers, of joints tool_changer_lock (60 messages); elbow, shoulder_lift, "
        "shoulder_pan, wrist_1, wrist_2, wrist_3 (420 messages): give the joint names"
    )
    # the robot's joint names, as run.sh gives them, read the same
    robot = tmp_path / "arm.yaml"
    robot.write_text(
        "name: arm\nlinks:\n"
        + "".join(f"  - {{joint: {j}, a: 100, d: 10, alpha: 0}}\n" for j in joints)
    )
    by_robot = touches_from_bag(bag, *topics, label_topic="/probe/plane", robot=load_robot(robot))
    np.testing.assert_array_equal(by_robot.touches.q, found[0].touches.q)


def test_example_recording_script_writes_the_shipped_recording(tmp_path):
    """record_from_simulation.py, run again, writes the shipped bag and its export."""
    script = EXAMPLE / "record_from_simulation.py"
    planecal = shlex.join([sys.executable, "-m", "planecal.cli"])
    subprocess.run([sys.executable, script, planecal, tmp_path], check=True, timeout=120)
    shipped, written = read_example(EXAMPLE), read_example(tmp_path)
    for shipped_csv, written_csv in zip(shipped, written, strict=True):
        assert list(written_csv.columns) == list(shipped_csv.columns)
        assert list(written_csv.iloc[:, 0]) == list(shipped_csv.iloc[:, 0])  # the stamps
    np.testing.assert_allclose(written[1].iloc[:, 1:], shipped[1].iloc[:, 1:], rtol=0, atol=1e-12)
    assert list(written[0].plane) == list(shipped[0].plane)
    topics = ("/joint_states", "/probe/trigger")
    joints = list(shipped[1].columns.drop("stamp"))
    again, shipped_bag = (
        touches_from_bag(b / "session", *topics, label_topic="/probe/plane", joint_names=joints)
        for b in (tmp_path, EXAMPLE)
    )
    np.testing.assert_array_equal(again.stamps, shipped_bag.stamps)
    np.testing.assert_array_equal(again.touches.labels, shipped_bag.touches.labels)
    np.testing.assert_allclose(again.touches.q, shipped_bag.touches.q, rtol=0, atol=1e-12)


@pytest.mark.parametrize("stamp", ["1e999999999", "nan", "12:00", "1e30"])
def test_a_labels_csv_stamp_that_is_no_time_is_refused_with_its_line(tmp_path, stamp):
    """Stamps too large for decimal arithmetic, or for nanoseconds in 64 bits, or not numbers."""
    from planecal.models.bags import read_labels

    labels = tmp_path / "labels.csv"
    labels.write_text(f"stamp,label\n1.0,T\n{stamp},W\n")
    with pytest.raises(InputError, match="not a stamp in seconds") as refused:
        read_labels(labels)
    assert refused.value.line == 3


def test_a_file_that_cannot_be_read_is_named_not_a_traceback(tmp_path):
    """A path that is neither a bag file nor a readable file: a FIFO is not opened (it would
    block), and the message names the path."""
    import os

    fifo = tmp_path / "session.pipe"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="neither a ROS 1 .bag file nor a ROS 2 bag") as refused:
        touches_from_bag(
            fifo, joints_topic="/joint_states", trigger_topic="/probe/trigger", label_topic="/p"
        )
    assert str(fifo) in str(refused.value)
