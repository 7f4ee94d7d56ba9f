"""The kinematics passes' cos and sin (:mod:`planecal.models.trig`) against numpy's (libm)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planecal.models.trig import REDUCTION_LIMIT, TABLE_SIZE, cos_sin

ULPS = 2  # libm is within 1 ulp of the truth, the table's reduction within about 1.5


def ulps_off(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    return np.abs(values - reference) / np.spacing(np.abs(reference))


@pytest.mark.parametrize(
    "low, high",
    [
        (-7.0, 7.0),
        (-1e-3, 1e-3),
        (3.1, 3.2),
        (1.55, 1.6),
        (-400.0, 400.0),
        (0.9 * REDUCTION_LIMIT, REDUCTION_LIMIT),
    ],
)
def test_cos_and_sin_are_within_two_ulp_of_numpys(low, high):
    x = np.random.default_rng(0).uniform(low, high, 100_000)
    cos, sin = cos_sin(x)
    assert ulps_off(cos, np.cos(x)).max() <= ULPS and ulps_off(sin, np.sin(x)).max() <= ULPS


@settings(max_examples=300, deadline=None)
@given(st.floats(-2 * REDUCTION_LIMIT, 2 * REDUCTION_LIMIT))
def test_any_angle_is_within_two_ulp(x):
    cos, sin = cos_sin(np.array([x]))
    assert ulps_off(cos, np.cos([x]))[0] <= ULPS and ulps_off(sin, np.sin([x]))[0] <= ULPS


def test_multiples_of_the_table_step_and_of_pi_keep_their_accuracy():
    """Near a multiple of the step r is a difference of nearly equal numbers: the step's three parts
    keep it exact, so sin of the float nearest k pi (r ~ 1e-16 k) is right to the last bits."""
    k = np.arange(-2000, 2001)
    for x in (k * np.pi, k * (2 * np.pi / TABLE_SIZE), k * np.pi / 2):
        cos, sin = cos_sin(x)
        assert ulps_off(cos, np.cos(x)).max() <= ULPS and ulps_off(sin, np.sin(x)).max() <= ULPS


def test_exact_values_shapes_and_what_numpy_takes_over():
    cos, sin = cos_sin(np.zeros((2, 3)))
    assert np.array_equal(cos, np.ones((2, 3))) and np.array_equal(sin, np.zeros((2, 3)))
    q = np.random.default_rng(1).uniform(-3, 3, (50, 6))
    cos, sin = cos_sin(q.T)  # the readings' columns: rows contiguous
    assert cos.shape == (6, 50) and cos.flags.c_contiguous and sin.flags.c_contiguous
    odd = np.array([np.nan, 1e300, -3 * REDUCTION_LIMIT, np.inf, -np.inf, 0.5])
    with warnings.catch_warnings():
        warnings.simplefilter(
            "error"
        )  # the reduction's overflows are its own; numpy warns of cos(inf) itself
        cos, sin = cos_sin(odd[:3])
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(cos, np.cos(odd[:3]))  # numpy's own beyond the reduction
        np.testing.assert_array_equal(sin, np.sin(odd[:3]))
        cos, sin = cos_sin(odd)
    assert (
        np.isnan(cos[:5]).sum() == 3
        and np.isnan(sin[3:5]).all()
        and cos[5] == np.cos(0.5)
        or ulps_off(cos[5:], np.cos(odd[5:]))[0] <= ULPS
    )
    assert cos_sin(np.empty((6, 0)))[0].shape == (6, 0)
    # one block or several, any layout: the same numbers (blocks are elementwise)
    long = np.random.default_rng(2).uniform(
        -3, 3, (40_000, 6)
    )  # 240 000 angles, read as (6, 40 000)
    cos, sin = cos_sin(long.T)
    assert cos.flags.c_contiguous and cos.shape == (6, 40_000)
    np.testing.assert_array_equal(cos[:, -100:], cos_sin(long[-100:].T)[0])
    np.testing.assert_array_equal(sin, cos_sin(np.ascontiguousarray(long.T))[1])
    assert ulps_off(sin, np.sin(long.T)).max() <= ULPS


def test_a_few_angles_at_a_time_give_the_bits_of_a_block():
    """A handful of angles (a robot's constant thetas, one configuration) go one by one in
    Python floats; a tip must be the same bits alone and in a batch, so they must match."""
    rng = np.random.default_rng(3)
    x = np.concatenate(
        [
            rng.uniform(-50, 50, 20_000),
            rng.uniform(-1e-3, 1e-3, 500),
            np.arange(-300, 300) * np.pi,
            [0.0, -0.0, -1e-300, 5e-324, 1e9, np.nan],
        ]
    )
    whole = cos_sin(x)
    for size in (1, 6, 24):
        parts = [cos_sin(x[k : k + size]) for k in range(0, len(x), size)]
        for values, one in zip(whole, zip(*parts)):
            assert values.tobytes() == np.concatenate(one).tobytes()


def test_readings_of_many_sets_in_one_call_are_each_sets_own():
    from planecal.models.chain import Readings
    from planecal.models.data import TouchSet

    rng = np.random.default_rng(4)
    qs = [rng.uniform(-3, 3, (n, 6)) for n in (1, 40, 200)]
    for together, q in zip(Readings.many(qs), qs):
        alone = Readings.with_trig(q)
        assert together.q is q and together.cos.tobytes() == alone.cos.tobytes()
        assert together.sin.tobytes() == alone.sin.tobytes()
    sets = [TouchSet(np.array(["A"] * len(q)), q, "test") for q in qs]
    computed = sets[1].readings  # already computed: kept
    TouchSet.carry_readings(sets)
    assert sets[1].readings is computed
    assert all(t.readings.cos.tobytes() == Readings.with_trig(t.q).cos.tobytes() for t in sets)
