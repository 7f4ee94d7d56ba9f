"""What the plausibility gate and the diagnosis cost, as ratios measured in the same run.

    python benchmarks/bench_plausibility.py [--per-plane 40 30000] [--repeats 5]

For each size (touches per plane of the paper setup with a gauge: 4 planes, so 40 -> 160 touches,
30000 -> 120 000) it times, on the same simulated data, the bare calibration (the problem built and
solved, without the gate) and ``planecal.calibrate`` (the same plus the checks of the nominal robot,
of the touch geometry and of the result), alternating, the best of ``--repeats`` each, and prints
the overhead; and the gate's checks alone on the bare result (the part of the difference that is not
timing noise, which at 120 000 touches on a shared machine is larger).  A sound fit pays only the
gate: the diagnosis refits run on failure, and the last line times a refused calibration
(the gauge negated) against the sound one at the smallest size, to show what a failure costs.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

TARGET_OVERHEAD = 0.20  # target: the gate adds under 20 % to a paper-size calibration


def best_times(functions, repeats: int) -> list[float]:
    """The best time of each of ``functions`` over ``repeats`` rounds that call each in turn."""
    times = [[] for _ in functions]
    for _ in range(repeats):
        for function, spent in zip(functions, times):
            start = time.perf_counter()
            function()
            spent.append(time.perf_counter() - start)
    return [min(spent) for spent in times]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--per-plane", type=int, nargs="+", default=[40, 30000])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    from planecal import solvers
    from planecal.calibration.flow import calibrate, check_nominal
    from planecal.calibration.gate import check_geometry, check_result
    from planecal.models.data import Gauge
    from planecal.models.errors import PlanecalError
    from planecal.models.identifiability import identifiable_problem
    from planecal.models.priors import ASSUMED_NOISE_MM, PriorScales
    from planecal.models.simulate import paper_spec, simulate

    print(
        f"{'touches':>8} {'bare (s)':>10} {'gated (s)':>10} {'overhead':>9} {'checks (s)':>11} "
        f"{'checks/bare':>12}"
    )
    for per_plane in args.per_plane:
        data = simulate(
            paper_spec(gauge=True, touches_per_plane=per_plane, encoder_noise=1e-5, seed=0)
        )
        backend = solvers.get_solver("lm")

        def bare(data=data, backend=backend):
            problem = identifiable_problem(
                data.nominal, data.planes, data.touches, "point-to-plane"
            )[0]
            result = backend.solve(problem)
            assert result.ok
            return problem, result

        def gated(data=data):
            assert calibrate(data.nominal, data.planes, data.touches).plausibility.passed

        problem, result = bare()

        def checks(data=data, backend=backend, problem=problem, result=result):
            check_nominal(data.nominal)
            geometry = check_geometry(data.nominal, data.touches, ASSUMED_NOISE_MM)
            assert check_result(
                problem, result, PriorScales(), ASSUMED_NOISE_MM, backend, geometry=geometry
            ).passed

        repeats = args.repeats if per_plane < 1000 else max(1, args.repeats // 2)
        t_bare, t_gated, t_checks = best_times([bare, gated, checks], repeats)
        overhead = t_gated / t_bare - 1
        flag = (
            ""
            if per_plane > 1000 or overhead < TARGET_OVERHEAD
            else f"  (target < {TARGET_OVERHEAD:.0%})"
        )
        print(
            f"{len(data.touches):>8} {t_bare:>10.4f} {t_gated:>10.4f} {overhead:>+9.1%} "
            f"{t_checks:>11.4f} {t_checks / t_bare:>12.2%}{flag}"
        )

    data = simulate(
        paper_spec(gauge=True, touches_per_plane=min(args.per_plane), encoder_noise=1e-5, seed=0)
    )
    mirrored = replace(data.planes, gauges=[Gauge("Z", "Z2", -200.0)])

    def refused():
        try:
            calibrate(data.nominal, mirrored, data.touches)
        except PlanecalError:
            return
        raise AssertionError("the negated gauge was not refused")

    t_sound, t_refused = best_times(
        [lambda: calibrate(data.nominal, data.planes, data.touches), refused], args.repeats
    )
    print(
        f"refused (negated gauge, with its diagnosis refits) at {len(data.touches)} touches: "
        f"{t_refused:.4f} s, {t_refused / t_sound:.1f} x the sound calibration ({t_sound:.4f} s)"
    )


if __name__ == "__main__":
    main()
