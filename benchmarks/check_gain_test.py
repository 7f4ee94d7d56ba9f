"""How often the small-data model choice's "significant gain" is wrong on fresh touches
(not a test).

    python benchmarks/check_gain_test.py [--jobs 2]

Calibrates simulated small data sets with the default model choice (``planecal.calibrate``,
cross-validation among the nominal model, the minimal set and the MAP fit) and, where a fitted
model is chosen, compares what its held-out gain test says with what fresh touches of the same
planes show (their RMS distance from the planes fitted to the calibration touches, the chosen
robot against the nominal one).  Two families: the paper's robots (UR5, PUMA 560 paper and
Craig) on one to three of the paper's planes with 6, 9 or 14 touches each and 0, 2e-5 or 1e-4 rad
encoder noise; and 7- and 10-joint chains touching one table of unknown pose (10-24 touches),
the UR5 and PUMA 560 on two planes of unknown normal (5-11 touches each).  Each chosen model's
gain is judged by the corrected test :class:`planecal.calibration.model_choice.Gain` and by a
plain paired t test over the held-out touches, on the same held-out distances.
"""

from __future__ import annotations

import argparse
import itertools
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np
from scipy.special import stdtrit

from planecal.calibration import model_choice
from planecal.calibration.flow import calibrate
from planecal.experiments.metrics import plane_deviations, rms
from planecal.models.errors import PlanecalError
from planecal.models.kinematics import make_robot
from planecal.models.planes import fit_planes
from planecal.models.simulate import SimulatedPlane, SimulationSpec, paper_spec, simulate


def chain(joints: int):
    links = [
        {
            "a": 60.0 + 5.0 * (i % 3),
            "d": 30.0 * (i % 2),
            "alpha": np.pi / 2 * (-1) ** (i + 1),
            "theta": 0.0,
        }
        for i in range(joints)
    ]
    return make_robot(
        f"chain{joints}", "dh", links, tool=[0.0, 0.0, 50.0], joint_limits=[[-1.2, 1.2]] * joints
    )


def cases() -> list[tuple[str, SimulationSpec]]:
    found = []
    for robot, planes, per_plane, noise, seed in itertools.product(
        ("ur5", "puma560-paper", "puma560-craig"),
        (1, 2, 3),
        (6, 9, 14),
        (0.0, 2e-5, 1e-4),
        range(4),
    ):
        spec = paper_spec(
            robot=robot,
            touches_per_plane=per_plane,
            seed=100 + seed,
            test_touches_per_plane=30,
            encoder_noise=noise,
        )
        chosen = (
            (SimulatedPlane("Z", (0.0, 0.0, 1.0), 0.0),) if planes == 1 else spec.planes[:planes]
        )
        found.append((f"{robot}, {planes} plane(s)", replace(spec, planes=chosen, gauges=())))
    for joints, per_plane, noise, seed in itertools.product(
        (7, 10), (10, 16, 24), (1e-5, 1e-4), range(3)
    ):
        table = SimulatedPlane("T", (0.0, 0.0, 1.0), -200.0, normal_known=False)
        found.append(
            (
                f"chain{joints}, one table",
                SimulationSpec(
                    robot=chain(joints),
                    planes=(table,),
                    touches_per_plane=per_plane,
                    test_touches_per_plane=40,
                    encoder_noise=noise,
                    seed=500 + seed,
                ),
            )
        )
    for robot, per_plane, noise, seed in itertools.product(
        ("ur5", "puma560-paper"), (5, 8, 11), (0.0, 5e-5), range(4)
    ):
        spec = paper_spec(
            robot=robot,
            touches_per_plane=per_plane,
            seed=700 + seed,
            test_touches_per_plane=40,
            encoder_noise=noise,
        )
        unknown = tuple(replace(p, normal_known=False) for p in spec.planes[1:3])
        found.append(
            (f"{robot}, 2 planes of unknown normal", replace(spec, planes=unknown, gauges=()))
        )
    return found


def plain_paired_t(nominal: np.ndarray, chosen: np.ndarray, fold_of: np.ndarray) -> bool:
    d = (nominal**2 - chosen**2)[fold_of >= 0]
    return d.mean() / (d.std(ddof=1) / np.sqrt(len(d))) > stdtrit(
        len(d) - 1, 1 - model_choice.GAIN_LEVEL
    )


def judge(case: tuple[str, SimulationSpec]) -> dict:
    """One case: whether a fitted model was chosen, both tests' verdicts and the fresh RMS."""
    name, spec = case
    seen = {}
    held_out = model_choice.held_out

    def spy(problems, solver, fold_of, *refits):
        seen["held"], why = held_out(problems, solver, fold_of, *refits)
        seen["fold_of"] = fold_of
        return seen["held"], why

    model_choice.held_out = spy
    ds = simulate(spec)
    try:
        calibration = calibrate(ds.nominal, ds.planes, ds.touches)
    except PlanecalError:
        return {"name": name, "outcome": "refused"}
    finally:
        model_choice.held_out = held_out
    chosen = calibration.selection.chosen if calibration.selection else None
    if not chosen:
        return {"name": name, "outcome": "no fitted model chosen"}

    def fresh(robot) -> float:
        return rms(
            plane_deviations(robot, ds.test_touches, fit_planes(robot, ds.planes, ds.touches))
        )

    held, fold_of = seen["held"], seen["fold_of"]
    return {
        "name": name,
        "outcome": "fitted",
        "corrected": calibration.selection.gain.significant,
        "plain": bool(plain_paired_t(held[0], held[chosen], fold_of)),
        "worse": fresh(calibration.result.robot) > fresh(ds.nominal),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    all_cases = cases()
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(judge, all_cases, chunksize=4))
    fitted = [r for r in rows if r["outcome"] == "fitted"]
    print(
        f"{len(all_cases)} small data sets: {len(fitted)} chose a fitted model, "
        f"{sum(r['outcome'] == 'refused' for r in rows)} refused by the plausibility gate, "
        f"{sum(r['outcome'] == 'no fitted model chosen' for r in rows)} kept the nominal model"
    )
    worse = sum(r["worse"] for r in fitted)
    print(f"  the chosen model predicts fresh touches worse than the nominal robot: {worse}")
    for test in ("plain", "corrected"):
        called = [r for r in fitted if r[test]]
        print(
            f"  {test:9} test: {len(called)} gains called significant, "
            f"{sum(r['worse'] for r in called)} of them worse on fresh touches; "
            f"{sum(not r[test] and not r['worse'] for r in fitted)} not significant but better"
        )
    for r in fitted:
        if r["worse"]:
            print(
                f"    worse: {r['name']} (plain: {'significant' if r['plain'] else 'not'}, "
                f"corrected: {'significant' if r['corrected'] else 'not'})"
            )


if __name__ == "__main__":
    main()
