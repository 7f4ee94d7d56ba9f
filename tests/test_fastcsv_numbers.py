"""The vectorised CSV reader's numbers are the doubles ``float`` makes of their text, bit for bit:
plain decimals read as integers and divided in extended precision (including the decimals whose
quotient rounds to a point halfway between two doubles, where rounding twice would be wrong),
and every other number by numpy's float parser; a large file is read a part at a time, with the
same result."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from planecal.models import fastcsv

WIDTH = 4  # readings a row


def body_of(texts: list[str]) -> bytes:
    texts = texts + ["0"] * (-len(texts) % WIDTH)
    return "\n".join(",".join(texts[i : i + WIDTH]) for i in range(0, len(texts), WIDTH)).encode()


def read(texts: list[str], plain: bool) -> tuple[np.ndarray, np.ndarray]:
    """(the reader's values, float's), the plain-decimal path taken where ``plain``."""
    body = body_of(texts)
    layout = fastcsv._layout(body, WIDTH)
    values = fastcsv.readings(body, layout, list(range(WIDTH)))
    assert (fastcsv._plain_decimals(body, layout, list(range(WIDTH))) is not None) == plain
    expected = np.array([float(t) for t in body.decode().replace("\n", ",").split(",")])
    return values.ravel(), expected


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


needs_extended = pytest.mark.skipif(
    fastcsv._powers_of_ten() is None, reason="no x87 extended precision here"
)


def random_decimals(rng, count: int) -> list[str]:
    """Decimals of 1-17 digits, the point anywhere or nowhere, a sign or none."""
    texts = []
    for digits in rng.integers(1, 18, count).tolist():
        text = "".join(map(str, rng.integers(0, 10, digits).tolist()))
        cut = int(rng.integers(0, digits + 1))
        text = text[:cut] + ("." if rng.random() < 0.9 else "") + text[cut:]
        texts.append(str(rng.choice(["", "-", "+"])) + text)
    return texts


def near_midpoints(rng, tries: int) -> list[str]:
    """18- and 19-digit decimals that are not halfway between two doubles but whose quotient,
    rounded to 64 bits, is."""
    found = []
    for _ in range(tries):
        d = float(rng.uniform(1, 1000)) * 10.0 ** int(rng.integers(-6, 6))
        middle = (Fraction(d) + Fraction(math.nextafter(d, math.inf))) / 2
        half_ulp = Fraction(2) ** (math.floor(math.log2(middle)) - 64)
        for digits in (18, 19):
            k = digits - 1 - math.floor(math.log10(middle))
            x = Fraction(round(middle * 10**k), 10**k)
            mantissa = int(x * 10**k)
            if (
                0 < k <= fastcsv.MAX_FRACTION
                and mantissa < 2**63
                and 0 < abs(x - middle) < half_ulp
            ):
                text = str(mantissa).rjust(k + 1, "0")
                found.append(f"{text[:-k]}.{text[-k:]}")
    return found


@needs_extended
def test_plain_decimals_are_floats_bit_for_bit():
    values, expected = read(random_decimals(np.random.default_rng(0), 40_000), plain=True)
    assert same_bits(values, expected)


@needs_extended
def test_zeros_keep_their_sign_and_edge_decimals_their_value():
    zeros = ["-0", "-0.0", "0", "0.000", "-.0", "+0."]
    edges = [".5", "5.", "+1.5", "  1.25", "-00001.5000", "9223372036854775807"]
    edges += ["4503599627370496.5", "9007199254740993", "0." + "0" * 26 + "1"]  # ties; 10**-27
    values, expected = read(zeros + edges, plain=True)
    assert same_bits(values, expected)
    assert np.signbit(values[: len(zeros)]).tolist() == [True, True, False, False, True, False]


@needs_extended
def test_decimals_whose_quotient_lands_halfway_are_still_rounded_once():
    texts = near_midpoints(np.random.default_rng(1), 2_000)
    assert len(texts) > 100
    values, expected = read(texts, plain=True)
    assert same_bits(values, expected)
    powers = fastcsv._powers_of_ten()  # rounded twice, without the halfway check: wrong for some
    twice = [
        float(np.longdouble(int(t.replace(".", ""))) / powers[len(t) - 1 - t.index(".")])
        for t in texts
    ]
    assert (np.array(twice) != expected[: len(texts)]).any()


@pytest.mark.parametrize(
    "odd",
    [
        "1e-3",  # an exponent
        "12345678901234567890.5",  # digits past an int64
        "0." + "0" * 27 + "1",  # digits after the point past 10**27
        "1.5 ",  # a space after the number
        "inf",
    ],
)
def test_other_numbers_take_the_float_parser(odd):
    rng = np.random.default_rng(2)
    values, expected = read(random_decimals(rng, 200) + [odd], plain=False)
    assert same_bits(values, expected)


def test_a_field_with_two_points_is_not_a_number():
    body = body_of(["1.2.3", "1", "2", "3"])
    assert fastcsv.readings(body, fastcsv._layout(body, WIDTH), list(range(WIDTH))) is None


def test_a_file_read_in_parts_reads_as_in_one(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    texts = random_decimals(rng, 3 * 500)
    labels = rng.choice(["X", "Y", "Gauge"], 500)
    rows = [f"{label},{','.join(texts[3 * k : 3 * k + 3])}" for k, label in enumerate(labels)]
    path = tmp_path / "t.csv"
    path.write_text("plane,q1,q2,q3\n" + "\n".join(rows) + "\n")
    needed = ["plane", "q1", "q2", "q3"]
    whole = fastcsv.read_clean(path, needed, "plane", 1e18)
    monkeypatch.setattr(fastcsv, "PART_BYTES", 256)
    parts = fastcsv.read_clean(path, needed, "plane", 1e18)
    assert whole is not None and parts is not None
    assert whole[0] == parts[0] and whole[1].dtype == parts[1].dtype
    assert np.array_equal(whole[1], parts[1]) and whole[1].tolist() == labels.tolist()
    assert same_bits(whole[2].ravel(), parts[2].ravel()) and np.array_equal(whole[3], parts[3])
    assert same_bits(whole[2].ravel(), np.array([float(t) for t in texts]))
