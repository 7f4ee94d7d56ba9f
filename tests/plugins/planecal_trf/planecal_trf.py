"""A planecal back-end in a package of its own: SciPy's trust-region-reflective least squares."""

import numpy as np

from planecal.solvers import Outcome, Solver, Status

# least_squares' status: -1 improper input, 0 evaluation cap reached, 1-4 a tolerance met
STATUS = dict.fromkeys(range(1, 5), Status.CONVERGED) | {
    -1: Status.FAILED,
    0: Status.MAX_ITERATIONS,
}


class TrfSolver(Solver):
    """``least_squares(method="trf")`` on r(x) stacked with the prior rows sqrt(Lambda) x, within
    the problem's bounds; ``max_iterations`` caps the residual evaluations."""

    name = "trf"
    requires = ("scipy",)
    supports_bounds = True
    defaults = {"max_iterations": 200, "ftol": 1e-12, "xtol": 1e-10, "gtol": 1e-10}

    def _solve(self, problem, state):
        from scipy.optimize import least_squares  # imported to solve: listing stays light

        o, root_ridge, history = self.options, np.sqrt(problem.ridge), []

        def residual(x):
            return np.concatenate([problem.residual(x), root_ridge * x])

        def jacobian(x):  # evaluated at the start and at each accepted step: the cost history
            r, J = problem.residual_jacobian(x)
            history.append(problem.cost(x, residual=r))
            return np.vstack([J, np.diag(root_ridge)])

        bounds = problem.bounds or (-np.inf, np.inf)
        settings = {"max_nfev": o["max_iterations"], **{k: o[k] for k in ("ftol", "xtol", "gtol")}}
        fit = least_squares(residual, problem.x0, jacobian, bounds, method="trf", **settings)
        info = {"evaluations": int(fit.nfev)}
        return Outcome(fit.x, STATUS[fit.status], fit.message, int(fit.njev), history, info)
