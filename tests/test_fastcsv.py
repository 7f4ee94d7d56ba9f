"""The vectorised CSV path reads clean files exactly as the line-by-line reader does and hands
every other file to it, so the file:line:field messages stay that reader's."""

import numpy as np
import pytest

from planecal.models import data
from planecal.models.checks import MAX_MAGNITUDE
from planecal.models.data import PlaneSet, PlaneSpec, load_joints, load_touches
from planecal.models.errors import InputError
from planecal.models.fastcsv import read_clean

PLANES = PlaneSet({"X": PlaneSpec("X"), "Y": PlaneSpec("Y")})
HEADER = "plane,q1,q2,q3"
ROWS = [
    "X,0.1,0.2,0.3",
    "X,0.4,0.5,-0.6",
    "X,1e-3,2,3",
    "Y,0.7,0.8,0.9",
    "Y,1.5,-2.5,3.25",
    " Y ,4,5,6",
]

CLEAN = {
    "plain": "\n".join([HEADER] + ROWS) + "\n",
    "no final newline": "\n".join([HEADER] + ROWS),
    "crlf": "\r\n".join([HEADER] + ROWS) + "\r\n",
    "byte order mark": "\ufeff" + "\n".join([HEADER] + ROWS) + "\n",
    "extra column and order": "q3,note,q1,plane,q2\n"
    + "\n".join(
        f"{q3},n{k},{q1},{label},{q2}"
        for k, (label, q1, q2, q3) in enumerate(r.split(",") for r in ROWS)
    )
    + "\n",
    "labels of one width": "\n".join(
        [HEADER] + [f" {label.strip()}," + rest for label, rest in (r.split(",", 1) for r in ROWS)]
    )
    + "\n",
}
DIRTY = {
    "blank line": "\n".join([HEADER] + ROWS[:3] + [""] + ROWS[3:]) + "\n",
    "whitespace line": "\n".join([HEADER] + ROWS[:3] + ["  "] + ROWS[3:]) + "\n",
    "blank first line": "\n" + "\n".join([HEADER] + ROWS) + "\n",
    "short row": "\n".join([HEADER] + ROWS[:2] + ["X,0.1,0.2"] + ROWS[3:]) + "\n",
    "long row": "\n".join([HEADER] + ROWS[:2] + ["X,0.1,0.2,0.3,9"] + ROWS[3:]) + "\n",
    "not a number": "\n".join([HEADER] + ROWS[:2] + ["X,0.1,abc,0.3"] + ROWS[3:]) + "\n",
    "empty reading": "\n".join([HEADER] + ROWS[:2] + ["X,0.1,,0.3"] + ROWS[3:]) + "\n",
    "nan": "\n".join([HEADER] + ROWS[:2] + ["X,0.1,nan,0.3"] + ROWS[3:]) + "\n",
    "inf": "\n".join([HEADER] + ROWS[:2] + ["X,0.1,0.2,-inf"] + ROWS[3:]) + "\n",
    "past the magnitude bound": "\n".join([HEADER] + ROWS[:2] + ["X,0.1,0.2,3e12"] + ROWS[3:])
    + "\n",
    "empty label": "\n".join([HEADER] + ROWS[:2] + [",0.1,0.2,0.3"] + ROWS[3:]) + "\n",
    "label NA": "\n".join([HEADER] + ROWS[:2] + ["NA,0.1,0.2,0.3"] + ROWS[3:]) + "\n",
    "comment line": "\n".join([HEADER] + ROWS[:2] + ["# X,1,2,3"] + ROWS[2:]) + "\n",
    "quoted line break": "\n".join([HEADER] + ROWS[:2] + ['"X\nX",0.1,0.2,0.3'] + ROWS[3:]) + "\n",
    "unknown plane": "\n".join([HEADER] + ROWS + ["Z,1,2,3"]) + "\n",
    "too few on a plane": "\n".join([HEADER] + ROWS[:5]) + "\n",
    "missing column": "plane,q1,q2\n" + "\n".join(r.rsplit(",", 1)[0] for r in ROWS) + "\n",
    "extra joint": HEADER + ",q4\n" + "\n".join(r + ",0" for r in ROWS) + "\n",
    "header only": HEADER + "\n",
    "empty": "",
}


def read_both(path, monkeypatch, **kwargs):
    """(fast result, line-by-line result), each a (labels, q, lines) triple or the error text."""

    def read():
        try:
            t = load_touches(path, n_joints=3, planes=PLANES, **kwargs)
        except InputError as exc:
            return str(exc)
        return t.labels.tolist(), t.q.tolist(), t.lines.tolist()

    fast = read()
    with monkeypatch.context() as m:
        m.setattr(data, "read_clean", lambda *args: None)
        slow = read()
    return fast, slow


@pytest.mark.parametrize("case", CLEAN)
def test_clean_files_take_the_fast_path_with_the_same_numbers(tmp_path, monkeypatch, case):
    path = tmp_path / "t.csv"
    path.write_bytes(CLEAN[case].encode("utf-8"))
    assert read_clean(path, ["plane", "q1", "q2", "q3"], "plane", MAX_MAGNITUDE) is not None
    fast, slow = read_both(path, monkeypatch, angle_unit="deg")
    assert fast == slow and not isinstance(fast, str)


@pytest.mark.parametrize("case", DIRTY)
def test_other_files_get_the_line_by_line_readers_answer(tmp_path, monkeypatch, case):
    path = tmp_path / "t.csv"
    path.write_bytes(DIRTY[case].encode("utf-8"))
    fast, slow = read_both(path, monkeypatch)
    assert fast == slow


def test_non_utf8_bytes_go_to_the_line_by_line_reader(tmp_path):
    path = tmp_path / "t.csv"
    path.write_bytes(("\n".join([HEADER] + ROWS) + "\n").encode("utf-8").replace(b"0.7", b"0\xff7"))
    assert read_clean(path, ["plane", "q1", "q2", "q3"], "plane", MAX_MAGNITUDE) is None


def test_a_field_longer_than_the_csv_limit_goes_to_the_line_by_line_reader(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text(
        HEADER
        + ",note\n"
        + "\n".join(r + ",x" for r in ROWS[:-1])
        + f"\n{ROWS[-1]},"
        + "x" * 131073
        + "\n"
    )
    assert read_clean(path, ["plane", "q1", "q2", "q3"], "plane", MAX_MAGNITUDE) is None


def test_joint_files_without_labels(tmp_path, monkeypatch):
    path = tmp_path / "j.csv"
    path.write_text("q1,q2,q3\n0.1,0.2,0.3\n4,5,6\n")
    q = load_joints(path, n_joints=3)
    with monkeypatch.context() as m:
        m.setattr(data, "read_clean", lambda *args: None)
        np.testing.assert_array_equal(q, load_joints(path, n_joints=3))
