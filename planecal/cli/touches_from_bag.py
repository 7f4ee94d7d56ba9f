"""``planecal touches-from-bag BAG --joints TOPIC --trigger TOPIC (--label-topic TOPIC | --labels
CSV) [--robot ROBOT] -o touches.csv``: the joint state at each probe trigger of a ROS 1 or ROS 2
bag, read with the pure-Python ``rosbags`` (no ROS installation), as ``touches.csv`` with each
touch's stamp."""

from __future__ import annotations

from pathlib import Path

from planecal.cli.outputs import check_output, writing
from planecal.models.bags import TIMES, seconds, touches_from_bag
from planecal.models.robots import load_robot


def add_arguments(parser) -> None:
    parser.add_argument(
        "bag", help="a ROS 1 .bag file or a ROS 2 bag directory (sqlite3 or MCAP storage)"
    )
    parser.add_argument(
        "--joints",
        dest="joints_topic",
        required=True,
        metavar="TOPIC",
        help="the sensor_msgs/JointState topic, e.g. /joint_states",
    )
    parser.add_argument(
        "--trigger",
        dest="trigger_topic",
        required=True,
        metavar="TOPIC",
        help="the probe's trigger topic: each message is a touch (a std_msgs/Bool only where true)",
    )
    labels = parser.add_mutually_exclusive_group(required=True)
    labels.add_argument(
        "--label-topic",
        dest="label_topic",
        metavar="TOPIC",
        help="a std_msgs/String topic naming the plane being probed (the latest one is in force)",
    )
    labels.add_argument(
        "--labels",
        metavar="CSV",
        help="a CSV of stamp,label rows: each label in force from its stamp (seconds) on",
    )
    parser.add_argument(
        "--robot",
        help="robot.yaml or a built-in robot: name and order the joint columns as it does, check "
        "the joint count, convert prismatic readings from metres to its length unit",
    )
    parser.add_argument(
        "--joint-names",
        metavar="A,B,...",
        help="the joints to read, in column order (default the robot's joint names, else those "
        "of the first joint state, refused where other publishers share the topic)",
    )
    parser.add_argument(
        "--max-gap",
        type=float,
        metavar="SECONDS",
        help="the longest interval between joint states a trigger is interpolated across "
        "(default ten times the joint stream's median period)",
    )
    parser.add_argument(
        "--time",
        choices=TIMES,
        default="header",
        help="place messages by their header stamps (default; a type without a header by its "
        "receive time) or by the bag's receive times",
    )
    parser.add_argument("-o", "--output", required=True, help="the touches.csv to write")


def main(args) -> int:
    inputs = {"bag": args.bag, "labels": args.labels, "robot": args.robot}
    output = check_output(
        args.output, what="--output", inputs={k: v for k, v in inputs.items() if v is not None}
    )
    for part in bag_files(args.bag):  # a ROS 2 bag's metadata and storage files are inputs too
        check_output(output, what="--output", inputs={"bag": str(part)})
    robot = None if args.robot is None else load_robot(args.robot)
    names = None if args.joint_names is None else [n.strip() for n in args.joint_names.split(",")]
    found = touches_from_bag(
        args.bag,
        args.joints_topic,
        args.trigger_topic,
        label_topic=args.label_topic,
        labels=args.labels,
        joint_names=names,
        robot=robot,
        max_gap=args.max_gap,
        time=args.time,
    )
    with writing(output, "--output"):
        found.save(output)
    touches = found.touches
    planes = ", ".join(f"{label} {len(rows)}" for label, rows in touches.rows_of.items())
    first, last = int(found.stamps[0]), int(found.stamps[-1])
    print(
        f"wrote {args.output}: {len(touches)} touches on planes {planes}; joints "
        f"{', '.join(found.columns)}; stamps {seconds(first)} to {seconds(last)} s "
        f"({(last - first) / 1e9:.3f} s)"
    )
    return 0


def bag_files(bag) -> list[Path]:
    """The files of a ROS 2 bag directory, given as the directory or one of its storage files;
    none for anything else (a ROS 1 bag is the one file)."""
    path = Path(bag)
    folder = path if path.is_dir() else path.parent if path.suffix in (".db3", ".mcap") else None
    if folder is None or not (folder / "metadata.yaml").is_file():
        return []
    return sorted(p for p in folder.iterdir() if p.is_file())
