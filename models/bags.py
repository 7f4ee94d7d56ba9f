"""Touches read straight from a ROS bag: the joint state at each probe trigger.

A ROS 1 ``.bag`` file or a ROS 2 bag directory (sqlite3 or MCAP storage) is read with the
pure-Python ``rosbags`` package, so no ROS installation is needed.  Each message on the trigger
topic is a touch at its time; the arm's ``sensor_msgs/JointState`` positions are interpolated,
joint by joint, between the joint states on either side of that time; the plane label is the one
in force then (the latest ``std_msgs/String`` on a label topic, or a labels CSV).  Only the
three topics are deserialised, and the joint stream is held in memory: at most
:data:`MAX_JOINT_MESSAGES` joint states (8 bytes per joint and message and 8 for the stamp: ~0.1 GB
for 6 joints, an hour at 500 Hz); cut a longer bag to the probing before reading it.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
from dataclasses import dataclass
from decimal import Decimal, DecimalException
from pathlib import Path

import numpy as np

from .data import TouchSet
from .errors import InputError
from .files import LENGTH_UNITS, read_text, write_atomically

MAX_JOINT_MESSAGES = 2_000_000
GAP_PERIODS = 10  # the default max_gap, in median periods of the joint stream
JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
HEADER = "std_msgs/msg/Header"
BOOL = "std_msgs/msg/Bool"
TIMES = ("header", "receive")
NS = 10**9


@dataclass(frozen=True)
class BagTouches:
    """The touches read from a bag with what ``touches.csv`` keeps of them: each touch's stamp
    (integer nanoseconds, on the clock that placed it) and the joint columns' names."""

    touches: TouchSet
    stamps: np.ndarray
    columns: tuple[str, ...]

    def save(self, path) -> None:
        """Write ``touches.csv``: ``stamp,plane,<columns>``, stamps in seconds to the nanosecond,
        angles in radians (declared by a ``# angle_unit: rad`` comment) and prismatic readings as
        :func:`touches_from_bag` gave them, every float to its last digit."""
        out = io.StringIO()
        out.write("# angle_unit: rad\n")
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(["stamp", "plane", *self.columns])
        for stamp, label, q in zip(self.stamps, self.touches.labels, self.touches.q, strict=True):
            writer.writerow([seconds(stamp), str(label), *(repr(float(v)) for v in q)])
        write_atomically(path, out.getvalue())


def seconds(ns) -> str:
    """A stamp in integer nanoseconds as seconds, exactly: ``12.000345000``."""
    ns = int(ns)
    sign, ns = ("-", -ns) if ns < 0 else ("", ns)
    return f"{sign}{ns // NS}.{ns % NS:09d}"


def touches_from_bag(
    bag,
    joints_topic: str,
    trigger_topic: str,
    *,
    label_topic: str | None = None,
    labels=None,
    joint_names=None,
    robot=None,
    max_gap: float | None = None,
    time: str = "header",
) -> BagTouches:
    """The touches of a ROS bag: the joint readings at each probe trigger, with plane labels.

    Each message on ``trigger_topic`` is a touch (a ``std_msgs/Bool`` only where it is true:
    the contact, not the release) at its time: its header stamp where its type has a header (a
    ``std_msgs/Header`` is one), else the time the bag received it.  Each joint is interpolated
    linearly between the two joint states around that time (a revolute joint along the shorter
    arc, so a reading wrapped at +-pi is bridged, and given in the range of the nearer state's
    reading), and the touch's label is the latest ``std_msgs/String`` on ``label_topic``
    received at or before it, or the label in force at its stamp in the CSV ``labels``.  The
    result matches what :func:`~.data.load_touches` reads from the ``touches.csv`` that
    :meth:`BagTouches.save` writes.

    Parameters
    ----------
    bag : str or Path
        A ROS 1 ``.bag`` file, or a ROS 2 bag directory (its ``metadata.yaml`` beside the
        ``.db3`` or ``.mcap``; that file names the directory too).
    joints_topic : str
        The ``sensor_msgs/JointState`` topic (``/joint_states``).  Where the joints are named
        (``joint_names``, or a robot's joint names), messages naming none of them (another
        publisher's, a gripper's) are passed over; unnamed, a second publisher of as many
        joints is refused, since which is the arm is not to be guessed.
    trigger_topic : str
        The probe's trigger topic, of any message type.
    label_topic : str, optional
        A ``std_msgs/String`` topic naming the plane being probed; give it or ``labels``.
    labels : str or Path, optional
        A CSV with columns ``stamp`` (seconds, on the triggers' clock) and ``label`` (or
        ``plane``): each row's label is in force from its stamp until the next row's.
    joint_names : sequence of str, optional
        The joints, in column order (default: the robot's joint names, else those of the first
        joint state naming as many joints as the robot has, or of the first joint state, in
        its order).
    robot : Robot, optional
        Names and orders the columns as the robot does (its joint names, or q1..qN in the order
        of ``joint_names``), checks the joint count, and converts prismatic readings from ROS's
        metres to the robot's length unit.  Without it, prismatic readings stay in metres.
    max_gap : float, optional
        Seconds: the longest interval between two joint states a trigger may be interpolated
        across (default ten times the stream's median period: a few dropped messages are
        bridged, a pause in the recording is not).
    time : {"header", "receive"}
        Whose clock places the messages: their header stamps (the time of measurement; a
        message type without a header falls back to its receive time), or the bag's receive
        times throughout (for publishers that leave their stamps unset).

    Returns
    -------
    BagTouches
        The touches in trigger order (readings in radians), their stamps in nanoseconds and
        the joint column names.

    Raises
    ------
    InputError
        The bag is unreadable, empty, or lacks a topic (the message lists its topics); a topic
        has the wrong message type; the joints are unnamed and two publishers could be the
        arm; a joint state lacks a joint, holds more or fewer positions than names, or has an
        unset stamp or one not after the previous message's; a trigger lies before the first
        or after the last joint state, across a gap longer than ``max_gap``, or before the
        first label.  The message names the bag, and the topic and stamp.
    TypeError
        Both or neither of ``label_topic`` and ``labels`` are given, or both ``robot`` with
        joint names and ``joint_names``.
    """
    if (label_topic is None) == (labels is None):
        raise TypeError("give label_topic or labels, one of them")
    if time not in TIMES:
        raise InputError(f"expected one of {', '.join(TIMES)}, got {time!r}", field="time")
    if max_gap is not None and not (math.isfinite(max_gap) and max_gap > 0):
        raise InputError(f"expected a positive number of seconds, got {max_gap!r}", field="max_gap")
    if robot is not None and robot.joint_names and joint_names is not None:
        raise TypeError("the robot names its joints: give robot or joint_names, not both")
    if robot is not None and robot.joint_names:
        joint_names = list(robot.joint_names)
    schedule = None if labels is None else read_labels(labels)
    path = bag_path(bag)
    file = str(bag)
    with _open(path, file) as reader:
        topics = reader.topics
        if not reader.message_count:
            raise InputError("the bag holds no messages", file=file)
        wanted = {"joints_topic": joints_topic, "trigger_topic": trigger_topic}
        if label_topic is not None:
            wanted["label_topic"] = label_topic
        for parameter, topic in wanted.items():
            _check_topic(topics, topic, parameter, file)
        _check_type(topics, joints_topic, JOINT_STATE, "joints_topic", file)
        if label_topic is not None:
            _check_type(topics, label_topic, STRING, "label_topic", file)
        count = topics[joints_topic].msgcount
        if count > MAX_JOINT_MESSAGES:
            raise InputError(
                f"topic {joints_topic!r} holds {count} messages, more than the "
                f"{MAX_JOINT_MESSAGES} read at once: cut the bag to the probing first",
                file=file,
                field="joints_topic",
            )
        n_joints = None if robot is None else robot.n_joints
        names, stamps, q = _joint_stream(
            reader, joints_topic, count, joint_names, time, file, n_joints=n_joints
        )
        triggers = _trigger_times(reader, trigger_topic, time, file)
        if label_topic is not None:
            schedule = _label_messages(reader, label_topic, file)
    if robot is not None and len(names) != robot.n_joints:
        raise InputError(
            f"the robot has {robot.n_joints} joints but the joint states of {joints_topic!r} are "
            f"read as {len(names)} ({', '.join(names)})",
            file=file,
            field="joints_topic",
        )
    prismatic = np.zeros(len(names), bool) if robot is None else np.asarray(robot.is_prismatic)
    gap = _max_gap(stamps, max_gap, joints_topic, file)
    readings = interpolate(stamps, q, triggers, gap, prismatic, names=names, file=file)
    if robot is not None:
        readings[:, prismatic] *= 1000.0 / LENGTH_UNITS[robot.length_unit]  # metres, as ROS
    where = ("label_topic", label_topic) if label_topic is not None else ("labels", str(labels))
    plane = labels_at(triggers, *schedule, where=where, file=file)
    columns = tuple(robot.columns) if robot is not None else tuple(names)
    return BagTouches(TouchSet(plane, readings, file), triggers, columns)


def bag_path(bag) -> Path:
    """The path ``rosbags`` opens for ``bag``: a ``.bag`` file, or a ROS 2 bag directory (the
    directory of a ``.db3`` or ``.mcap`` file beside its ``metadata.yaml``)."""
    path = Path(bag)
    if not path.exists():
        raise InputError("no such bag file or directory", file=str(bag))
    if path.is_file() and path.suffix in (".db3", ".mcap"):
        if (path.parent / "metadata.yaml").is_file():
            return path.parent
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise InputError(
                "is a directory without metadata.yaml: not a ROS 2 bag directory", file=str(bag)
            )
        return path
    if path.suffix != ".bag":
        try:  # only a regular file is opened: a FIFO would block
            with open(path, "rb") if path.is_file() else contextlib.nullcontext(None) as handle:
                ros1 = handle is not None and handle.read(13) == b"#ROSBAG V2.0\n"
        except OSError as exc:
            raise InputError(f"cannot read it ({exc.strerror})", file=str(bag)) from None
        raise InputError(
            "is a ROS 1 bag: give it the name ending .bag that rosbags reads it by"
            if ros1
            else "is neither a ROS 1 .bag file nor a ROS 2 bag directory (with metadata.yaml)",
            file=str(bag),
        )
    return path


@contextlib.contextmanager
def _open(path: Path, file: str):
    """The bag open for reading: ``rosbags.highlevel.AnyReader``, with the ROS 2 Humble types
    for a bag that carries no message definitions."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with _bag_errors(file):
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    try:
        yield reader
    finally:
        reader.close()


@contextlib.contextmanager
def _bag_errors(file: str):
    """What ``rosbags`` raises on a damaged or foreign bag, as one InputError naming it."""
    try:
        yield
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"cannot read the bag ({type(exc).__name__}: {exc})", file=file) from None


def _messages(reader, topic: str, file: str):
    """(receive time in ns, message) of each message on ``topic``, in the bag's order."""
    connections = [c for c in reader.connections if c.topic == topic]
    with _bag_errors(file):
        for connection, received, raw in reader.messages(connections=connections):
            yield received, reader.deserialize(raw, connection.msgtype)


def _check_topic(topics, topic: str, parameter: str, file: str) -> None:
    if topic not in topics:
        listed = ", ".join(f"{name} ({info.msgtype})" for name, info in sorted(topics.items()))
        raise InputError(
            f"no topic {topic!r} in the bag; its topics: {listed}", file=file, field=parameter
        )
    if not topics[topic].msgcount:
        raise InputError(f"topic {topic!r} holds no messages", file=file, field=parameter)


def _check_type(topics, topic: str, msgtype: str, parameter: str, file: str) -> None:
    if topics[topic].msgtype != msgtype:
        raise InputError(
            f"topic {topic!r} is of type {topics[topic].msgtype}, not {msgtype}",
            file=file,
            field=parameter,
        )


def _stamp(message) -> int:
    return int(message.sec) * NS + int(message.nanosec)


def _header_stamp(message):
    """The header stamp of ``message`` (ns), or None where its type has no header."""
    header = getattr(message, "header", None)
    if header is not None and hasattr(header, "stamp"):
        return _stamp(header.stamp)
    if message.__msgtype__ == HEADER:
        return _stamp(message.stamp)
    return None


def _joint_stream(
    reader, topic: str, count: int, joint_names, time: str, file: str, *, n_joints=None
):
    """The joints' names, the joint states' stamps (ns, increasing) and positions (m, n), read
    into arrays of the topic's ``count`` messages (not a Python object per message).

    Named joints (``joint_names``) are read from every joint state naming them all, and the
    joint states naming none of them (another publisher's) are passed over.  Unnamed, they are
    those of the first joint state naming ``n_joints`` joints (any number where None), and a
    second publisher of as many joints is refused: which of them is the arm's is not for this
    function to guess."""
    names = None if joint_names is None else [str(n).strip() for n in joint_names]
    if names is not None and (not names or not all(names)):
        raise InputError(f"expected joint names, got {list(names)}", field="joint_names")
    if names is not None and len(set(names)) != len(names):
        raise InputError(f"names a joint twice: {', '.join(names)}", field="joint_names")
    named = names is not None
    layouts: dict[tuple, np.ndarray | None] = {}  # each name list seen: where the joints are
    others: dict[tuple, int] = {}  # unnamed: the other publishers' joints, and their messages
    stamps, q, m = np.empty(count, dtype=np.int64), None, 0
    for received, message in _messages(reader, topic, file):
        stamp = received if time == "receive" else _stamp(message.header.stamp)
        key = tuple(message.name)
        if names is None and n_joints is not None and len(key) != n_joints:
            continue  # not the arm's: the joints are those of the first that can be
        if key not in layouts:
            where = f"the joint state at {seconds(stamp)} s"
            if names is None:
                if not key or len(set(key)) != len(key):
                    raise InputError(
                        f"{where} names its joints {list(key)}: give the joint names "
                        "(`joint_names`)",
                        file=file,
                        field="joints_topic",
                    )
                names = list(key)
            layouts[key] = _layout(key, names, where, file)
        index = layouts[key]
        if index is None:
            if not named and (n_joints is None or len(key) == n_joints):
                others[frozenset(key)] = others.get(frozenset(key), 0) + 1
            continue
        if stamp == 0 and time == "header":
            raise InputError(
                f"the joint state received at {seconds(received)} s has an unset header stamp "
                "(0): its publisher does not stamp it; read by receive times (`time='receive'`)",
                file=file,
                field="joints_topic",
            )
        if len(message.name) != len(message.position):
            raise InputError(
                f"the joint state at {seconds(stamp)} s names {len(message.name)} joints but "
                f"holds {len(message.position)} positions",
                file=file,
                field="joints_topic",
            )
        if q is None:
            q = np.empty((count, len(names)))
        if m == count:
            raise InputError(
                f"the bag's index counts {count} messages on {topic} but it holds more: reindex "
                "the bag",
                file=file,
                field="joints_topic",
            )
        stamps[m] = stamp
        q[m] = message.position[index]
        m += 1
    if names is None:
        raise InputError(
            f"no joint state on {topic!r} names {n_joints} joints, as many as the robot has: "
            "give the joint names (`joint_names`)",
            file=file,
            field="joints_topic",
        )
    if others:
        sets = [(names, m), *((sorted(key), n) for key, n in others.items())]
        listed = "; ".join(f"{', '.join(key)} ({n} message{'s' * (n != 1)})" for key, n in sets)
        raise InputError(
            f"the joint states on {topic!r} come from {len(sets)} publishers, of joints "
            f"{listed}: give the joint names (`joint_names`, or a robot that names its joints)",
            file=file,
            field="joints_topic",
        )
    if not m:
        raise InputError(
            f"no joint state on {topic!r} holds the joints {', '.join(names)}",
            file=file,
            field="joints_topic",
        )
    stamps, q = stamps[:m], q[:m]
    _check_increasing(stamps, "joint state", topic, "joints_topic", file)
    return names, stamps, q


def _layout(key: tuple, names: list[str], where: str, file: str):
    """Where each of ``names`` is in a joint state naming ``key``: None where it names none of
    them (another publisher's message), an InputError where it names some but not all."""
    present = [n for n in names if n in key]
    if not present:
        return None
    if len(set(key)) != len(key):
        raise InputError(
            f"{where} names a joint twice: {list(key)}", file=file, field="joints_topic"
        )
    if len(present) != len(names):
        missing = [n for n in names if n not in key]
        raise InputError(
            f"{where} lacks joint(s) {', '.join(missing)} (it names {', '.join(key)})",
            file=file,
            field="joints_topic",
        )
    return np.array([key.index(n) for n in names])


def _check_increasing(stamps: np.ndarray, what: str, topic: str, parameter: str, file: str):
    back = np.flatnonzero(np.diff(stamps) <= 0)
    if back.size:
        k = back[0]
        raise InputError(
            f"the {what} at {seconds(stamps[k + 1])} s on {topic!r} is not after the one before "
            f"it, at {seconds(stamps[k])} s: the stamps must increase (a clock jump, or messages "
            "stamped by two clocks?)",
            file=file,
            field=parameter,
        )


def _trigger_times(reader, topic: str, time: str, file: str) -> np.ndarray:
    """Each trigger's time (ns): header stamp where the type has one, else receive time."""
    times = []
    for received, message in _messages(reader, topic, file):
        if message.__msgtype__ == BOOL and not message.data:
            continue  # the release
        stamp = _header_stamp(message) if time == "header" else None
        if stamp == 0:
            raise InputError(
                f"the trigger received at {seconds(received)} s has an unset header stamp (0): "
                "read by receive times (`time='receive'`)",
                file=file,
                field="trigger_topic",
            )
        times.append(received if stamp is None else stamp)
    if not times:
        raise InputError(f"no trigger on {topic!r} is true", file=file, field="trigger_topic")
    times = np.array(times, dtype=np.int64)
    _check_increasing(times, "trigger", topic, "trigger_topic", file)
    return times


def _label_messages(reader, topic: str, file: str):
    """The label topic's (receive times in ns, labels), a String with no text refused."""
    times, texts = [], []
    for received, message in _messages(reader, topic, file):
        text = str(message.data).strip()
        if not text:
            raise InputError(
                f"the label received at {seconds(received)} s is empty",
                file=file,
                field="label_topic",
            )
        times.append(received)
        texts.append(text)
    return np.array(times, dtype=np.int64), texts


def read_labels(path):
    """The labels CSV: (stamps in ns, increasing; labels).  Columns ``stamp`` (seconds) and
    ``label`` or ``plane``; other columns are ignored."""
    file = str(path)
    rows = [
        (k + 1, row)
        for k, row in enumerate(csv.reader(io.StringIO(read_text(path), newline="")))
        if any(c.strip() for c in row) and not row[0].lstrip().startswith("#")
    ]
    if not rows:
        raise InputError("file is empty", file=file)
    header_line, header = rows[0]
    header = [h.strip() for h in header]
    label = next((h for h in ("label", "plane") if h in header), None)
    if "stamp" not in header or label is None:
        raise InputError(
            "header needs columns stamp and label (or plane)", file=file, line=header_line
        )
    if len(rows) == 1:
        raise InputError("file has a header but no labels", file=file)
    at, of = header.index("stamp"), header.index(label)
    stamps, texts = [], []
    for line, row in rows[1:]:
        if len(row) != len(header):
            raise InputError(
                f"expected {len(header)} columns as in the header, got {len(row)}",
                file=file,
                line=line,
            )
        text = row[at].strip()
        try:
            value = Decimal(text)
            ns = int(value * NS)
        except (DecimalException, ValueError, OverflowError):  # decimal's overflow among them
            ns = None
        if ns is None or not value.is_finite() or abs(ns) >= 2**63:
            raise InputError(
                f"not a stamp in seconds: {text!r}", file=file, line=line, field="stamp"
            )
        if stamps and ns <= stamps[-1]:
            raise InputError(
                f"stamp {text} is not after the row before's: the rows must be in time order",
                file=file,
                line=line,
                field="stamp",
            )
        name = row[of].strip()
        if not name:
            raise InputError("the label is empty", file=file, line=line, field=label)
        stamps.append(ns)
        texts.append(name)
    return np.array(stamps, dtype=np.int64), texts


def _max_gap(stamps: np.ndarray, max_gap: float | None, topic: str, file: str) -> int:
    """The longest interpolation interval in ns: ``max_gap`` seconds, or GAP_PERIODS median
    periods of the joint stream."""
    if max_gap is not None:
        return int(round(max_gap * NS))
    if len(stamps) < 2:
        raise InputError(
            f"topic {topic!r} holds a single joint state: a touch needs one on either side",
            file=file,
            field="joints_topic",
        )
    return int(GAP_PERIODS * np.median(np.diff(stamps)))


def interpolate(stamps, q, times, max_gap: int, prismatic, *, names, file: str):
    """The readings at each of ``times`` (ns), linear between the joint states around it (the
    revolute joints along the shorter arc); a time outside the stream or between states more
    than ``max_gap`` ns apart refused, naming the trigger's stamp."""
    after = np.searchsorted(stamps, times, side="right")  # the first state later than the time
    exact = (after > 0) & (stamps[np.maximum(after - 1, 0)] == times)
    for k, (t, i) in enumerate(zip(times, after, strict=True)):
        if exact[k]:
            continue
        if i == 0 or i == len(stamps):
            side, edge = (
                ("before the first", stamps[0]) if i == 0 else ("after the last", stamps[-1])
            )
            raise InputError(
                f"the trigger at {seconds(t)} s (touch {k + 1}) lies {side} joint state, at "
                f"{seconds(edge)} s: record the joint states across every touch",
                file=file,
                field="trigger_topic",
            )
        if stamps[i] - stamps[i - 1] > max_gap:
            raise InputError(
                f"the trigger at {seconds(t)} s (touch {k + 1}) falls in a gap of the joint "
                f"states, from {seconds(stamps[i - 1])} s to {seconds(stamps[i])} s, longer than "
                f"{max_gap / NS:g} s (`max_gap`)",
                file=file,
                field="trigger_topic",
            )
    low = np.maximum(after - 1, 0)
    high = np.where(exact, low, np.minimum(after, len(stamps) - 1))
    span = (stamps[high] - stamps[low]).astype(float)
    weight = np.divide(
        (times - stamps[low]).astype(float), span, out=np.zeros(len(times)), where=span > 0
    )
    step = q[high] - q[low]
    turn = ~np.asarray(prismatic, bool)
    turns = np.zeros_like(step)
    turns[:, turn] = 2 * np.pi * np.round(step[:, turn] / (2 * np.pi))
    # along the shorter arc, given as the nearer state gives it: a reading wrapped at +-pi
    # (or at 0 and 2 pi) between the states stays in the range the joint's readings are in
    readings = q[low] + weight[:, None] * (step - turns) + (weight > 0.5)[:, None] * turns
    bad = np.argwhere(~np.isfinite(readings))
    if bad.size:
        k, j = bad[0]
        raise InputError(
            f"joint {names[j]} at the trigger at {seconds(times[k])} s (touch {k + 1}) is "
            f"{readings[k, j]}: a joint state around it holds no finite position",
            file=file,
            field="trigger_topic",
        )
    return readings


def labels_at(times, stamps, texts, *, where: tuple[str, str], file: str) -> np.ndarray:
    """The label in force at each of ``times``: the latest of ``stamps`` at or before it."""
    index = np.searchsorted(stamps, times, side="right") - 1
    early = np.flatnonzero(index < 0)
    if early.size:
        parameter, source = where
        raise InputError(
            f"the trigger at {seconds(times[early[0]])} s (touch {early[0] + 1}) comes before the "
            f"first label of {source}, at {seconds(stamps[0])} s",
            file=file,
            field=parameter,
        )
    return np.array([texts[i] for i in index])
