"""``ipopt``: CasADi + Ipopt on any formulation.

Two ways to give Ipopt the objective ``0.5 r'r + 0.5 x' Lambda x`` (box bounds from the problem):

* ``hessian="gauss-newton"`` (default) and ``"limited-memory"``: the NLP in the n unknowns only,
  its objective, gradient and Gauss-Newton Hessian ``J'J + Lambda`` CasADi callbacks onto the
  problem's own numpy residual and chunked normal equations (:meth:`Problem.factor`), so setup is
  constant and a solve linear in the touches; ``limited-memory`` lets Ipopt build an L-BFGS
  Hessian from the exact gradients instead.
* ``hessian="exact"``: exact second derivatives of a symbolic FK, ``map``-ped over the touches in
  an MX graph that does not grow with them, the Hessian assembled by the chain rule from per-touch
  SX derivatives (:func:`symbolic_residual`; CasADi's own Hessian through a map costs setup linear
  in the touches and is slower to evaluate).  ``jit=True`` compiles the per-touch functions with
  the system C compiler: a fixed extra setup for faster solves.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from planecal.models.compliance import gravity_torques
from planecal.models.errors import InputError
from planecal.models.formulations import casadi_xp
from planecal.models.problem import Problem

from .base import Outcome, Solver, Status, check_choice, check_flags, check_positive, register

# Ipopt's ApplicationReturnStatus names (as CasADi reports them) onto the shared enum.
IPOPT_STATUS = {
    "Solve_Succeeded": Status.CONVERGED,
    "Solved_To_Acceptable_Level": Status.CONVERGED,
    "Feasible_Point_Found": Status.STALLED,
    "Search_Direction_Becomes_Too_Small": Status.STALLED,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Diverging_Iterates": Status.DIVERGED,
    "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_CpuTime_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_WallTime_Exceeded": Status.MAX_ITERATIONS,
    "Error_In_Step_Computation": Status.NUMERICAL_ERROR,
    "Invalid_Number_Detected": Status.NUMERICAL_ERROR,
    "Restoration_Failed": Status.FAILED,
    "User_Requested_Stop": Status.FAILED,
    "Not_Enough_Degrees_Of_Freedom": Status.FAILED,
    "Invalid_Problem_Definition": Status.FAILED,
    "Invalid_Option": Status.FAILED,
    "Unrecoverable_Exception": Status.FAILED,
    "NonIpopt_Exception_Thrown": Status.FAILED,
    "Insufficient_Memory": Status.FAILED,
    "Internal_Error": Status.FAILED,
}
WATCHDOG_TRIGGER = (
    1  # shortened line searches before Ipopt's watchdog tries a full step (default 10)
)
HESSIANS = ("gauss-newton", "limited-memory", "exact")


def ipopt_status(return_status: str) -> tuple[Status, str]:
    """The shared status and a message for one of Ipopt's return statuses."""
    if return_status not in IPOPT_STATUS:
        return Status.FAILED, f"Ipopt returned an unrecognised status {return_status!r}"
    return IPOPT_STATUS[return_status], f"Ipopt: {return_status}"


@register
class Ipopt(Solver):
    name = "ipopt"
    requires = ("casadi",)
    supports_bounds = True
    failure_hint = (
        "ipopt's log (its status in the message above) names the step that failed; "
        "compare with `solver='lm'`"
    )
    defaults = {"hessian": "gauss-newton", "max_iterations": 200, "tol": 1e-10, "jit": False}

    def __init__(self, **options):
        super().__init__(**options)
        check_choice(self, "hessian", HESSIANS)
        check_positive(self, "max_iterations", "tol", integer=("max_iterations",))
        check_flags(self, "jit")
        if self.options["jit"] and self.options["hessian"] != "exact":
            raise InputError(
                "jit compiles the symbolic derivatives of hessian='exact'; the "
                f"{self.options['hessian']!r} Hessian has none to compile",
                field="ipopt.jit",
            )

    def _setup(self, problem: Problem):
        if self.options["hessian"] == "exact":
            return self._exact_setup(problem)
        nlp = numeric_nlp(
            problem.n_unknowns,
            self.options["hessian"],
            tuple(sorted(self._ipopt_options().items())),
        )
        nlp.target.problem = problem
        return {
            "solver": nlp.solver,
            "graph_nodes": nlp.graph_nodes,
            "parameter": np.zeros(0),
            "nlp": nlp,
        }

    def _ipopt_options(self) -> dict:
        o = self.options
        return {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": int(o["max_iterations"]),
            "ipopt.tol": float(o["tol"]),
            "ipopt.hessian_approximation": "limited-memory"
            if o["hessian"] == "limited-memory"
            else "exact",
            "ipopt.honor_original_bounds": "yes",  # Ipopt relaxes bounds by 1e-8 internally
            # near the optimum a step's decrease of f falls below f's rounding (n_joints eps reach
            # per residual): Armijo backtracking then halves exact steps on noise (25 trials per
            # iteration, 15 iterations at 120 000 touches); the watchdog tries the full step after
            # one shortened iteration and keeps it when the next iterates confirm the progress
            "ipopt.watchdog_shortened_iter_trigger": WATCHDOG_TRIGGER,
        }

    def _exact_setup(self, problem: Problem) -> dict:
        import casadi as ca

        x, q, _, f, hess = symbolic_residual(problem, self.options["jit"])
        weight, no_constraints = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", 0)
        hess_lag = ca.Function(
            "nlp_hess_l", [x, q, weight, no_constraints], [ca.triu(weight * hess)]
        )
        nodes = ca.Function("objective", [x, q], [f]).n_nodes() + hess_lag.n_nodes()
        solver = ca.nlpsol(
            "planecal_ipopt",
            "ipopt",
            {"x": x, "p": q, "f": f},
            {**self._ipopt_options(), "hess_lag": hess_lag},
        )
        return {"solver": solver, "graph_nodes": nodes, "parameter": joint_readings(problem)}

    def _solve(self, problem: Problem, state) -> Outcome:
        n = problem.n_unknowns
        lower, upper = problem.bounds or (np.full(n, -np.inf), np.full(n, np.inf))
        try:
            solution = state["solver"](x0=problem.x0, p=state["parameter"], lbx=lower, ubx=upper)
        finally:
            if "nlp" in state:  # the cached NLP must not keep the problem (and its touches) alive
                state["nlp"].target.problem = None
        stats = state["solver"].stats()
        status, message = ipopt_status(stats["return_status"])
        history = list(stats.get("iterations", {}).get("obj", []))
        info = {
            "return_status": stats["return_status"],
            "graph_nodes": state["graph_nodes"],
            "hessian": self.options["hessian"],
            "function_evaluations": int(stats.get("n_call_nlp_f", 0)),
        }
        return Outcome(
            np.array(solution["x"]).ravel(),
            status,
            message,
            int(stats["iter_count"]),
            history,
            info,
        )


def joint_readings(problem: Problem) -> np.ndarray:
    """The touches' joint readings as the NLP parameter: (n_joints, m) stacked column by column,
    each touch's gravity torques after its readings for a robot with compliant joints (the
    deflection c_i tau_i adds to reading i, :mod:`planecal.models.compliance`)."""
    q = problem.touches.q
    if problem.robot.compliance is None:
        return q.ravel()
    return np.concatenate([q, gravity_torques(problem.robot, q)], axis=1).ravel()


def _reading_width(problem: Problem) -> int:
    """Numbers per touch in :func:`joint_readings`."""
    return problem.robot.n_joints * (1 if problem.robot.compliance is None else 2)


@functools.cache
def _callback_class():
    """A CasADi Callback evaluating a Python function of dense inputs (defined on first use, so
    importing this module does not import CasADi); ``jacobian(name)``, where given, is the
    Callback of its Jacobian."""
    import casadi as ca

    class NumpyCallback(ca.Callback):
        def __init__(self, name, inputs, outputs, evaluate, jacobian=None):
            ca.Callback.__init__(self)
            self.inputs, self.outputs, self.evaluate, self.jacobian, self.derived = (
                inputs,
                outputs,
                evaluate,
                jacobian,
                [],
            )
            self.construct(name, {})

        def get_n_in(self):
            return len(self.inputs)

        def get_n_out(self):
            return len(self.outputs)

        def get_sparsity_in(self, i):
            return self.inputs[i]

        def get_sparsity_out(self, i):
            return self.outputs[i]

        def eval(self, args):
            return self.evaluate(np.array(args[0]).ravel(), *args[1:])

        def has_jacobian(self):
            return self.jacobian is not None

        def get_jacobian(self, name, inames, onames, opts):
            self.derived.append(self.jacobian(name))  # kept alive with this callback
            return self.derived[-1]

    return NumpyCallback


@dataclass
class Target:
    """The problem a cached numeric NLP's callbacks evaluate (set for each solve)."""

    problem: Problem | None = None


@dataclass(frozen=True)
class NumericNLP:
    solver: Any
    graph_nodes: int
    target: Target
    callbacks: tuple  # they must outlive the solver that calls them


_NUMERIC_NLPS = threading.local()  # per thread: a solver object runs one solve at a time


def numeric_nlp(n: int, hessian: str, options: tuple) -> NumericNLP:
    """The NLP in n unknowns of a numeric ``hessian`` ("gauss-newton", "limited-memory") with these
    nlpsol ``options`` (sorted pairs), built on its first use in this thread and reused after: its
    structure depends on n alone, and building its graph and nlpsol took a fifth of a paper-size
    solve.  Every solve starts Ipopt afresh from its x0 and bounds, so a reused NLP solves as a
    new one does, to the bit."""
    import casadi as ca

    cache = _NUMERIC_NLPS.__dict__.setdefault("cache", {})
    key = (n, hessian, options)
    if key in cache:
        return cache[key]
    opts, target = dict(options), Target()
    callbacks = numeric_objective(target, n)
    objective, opts["grad_f"], gauss_newton = callbacks
    x, q = ca.MX.sym("x", n), ca.MX.sym("q", 0)
    f = objective(x, q)
    if hessian == "gauss-newton":
        weight, no_constraints = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", 0)
        opts["hess_lag"] = ca.Function(
            "nlp_hess_l", [x, q, weight, no_constraints], [weight * gauss_newton(x, q)]
        )
    nodes = ca.Function("objective", [x, q], [f]).n_nodes() + (
        opts["hess_lag"].n_nodes() if "hess_lag" in opts else 0
    )
    solver = ca.nlpsol("planecal_ipopt", "ipopt", {"x": x, "p": q, "f": f}, opts)
    cache[key] = NumericNLP(solver, nodes, target, callbacks)
    return cache[key]


def numeric_objective(target: Target, n: int):
    """CasADi callbacks (x, p) of the objective, of (objective, gradient) and of the Gauss-Newton
    Hessian J'J + Lambda (its upper triangle), evaluated by the numpy residual and chunked normal
    equations of ``target.problem`` (n unknowns; p is empty: the touches are the problem's)."""
    import casadi as ca

    callback = _callback_class()
    dense, no_parameter = ca.Sparsity.dense, ca.Sparsity.dense(0, 1)
    upper = ca.Sparsity.upper(n)
    rows, cols = np.triu_indices(n)
    column_major = np.lexsort((rows, cols))  # the upper triangle's nonzeros column by column

    def gradient(x):
        problem = target.problem
        return problem.factor(x).gradient + problem.ridge * x

    def objective(x, p):
        # Ipopt asks for the gradient and Hessian at every trial point whose objective it accepts,
        # and with the Gauss-Newton Hessian's full steps nearly every trial is accepted: the factor
        # pass here gives the residual (the same bits as a kinematics pass of the tips alone) and
        # leaves the normal equations for them, one pass a point instead of two
        problem = target.problem
        problem.factor(x)
        return [problem.cost(x)]

    def objective_and_gradient(x, p):
        g = gradient(x)  # the factor pass leaves the residual there for the cost
        return [target.problem.cost(x), g]

    def gauss_newton(x, p):
        problem = target.problem
        H = problem.factor(x).gram + np.diag(problem.ridge)
        return [ca.DM(upper, H[rows[column_major], cols[column_major]])]

    def objective_jacobian(name):
        return callback(
            name,
            [dense(n, 1), no_parameter, dense(1, 1)],
            [dense(1, n), dense(1, 0)],
            lambda x, p, f: [gradient(x)[None, :], np.zeros((1, 0))],
        )

    return (
        callback(
            "objective", [dense(n, 1), no_parameter], [dense(1, 1)], objective, objective_jacobian
        ),
        callback(
            "objective_gradient",
            [dense(n, 1), no_parameter],
            [dense(1, 1), dense(n, 1)],
            objective_and_gradient,
        ),
        callback("gauss_newton_hessian", [dense(n, 1), no_parameter], [upper], gauss_newton),
    )


def _touch_functions(problem: Problem, jit: bool = False):
    """SX functions of one touch in the free-parameter unknowns: its tip, the tip's Jacobian
    (transposed, n_params x 3) and the Hessian of w . tip for a weight w (n_params x n_params);
    ``jit`` compiles them with the system C compiler."""
    import casadi as ca

    from planecal.models.kinematics import casadi_fk_function

    k, robot = problem.n_params, problem.robot
    xp, q, w = ca.SX.sym("xp", k), ca.SX.sym("q", _reading_width(problem)), ca.SX.sym("w", 3)
    select = np.zeros((problem.p0.size, k))
    select[problem.free_index, np.arange(k)] = problem.param_scale
    params = ca.DM(problem.p0) + ca.mtimes(ca.DM(select), xp)
    readings = [q[j] for j in range(robot.n_joints)]
    for joint, index, _ in robot.compliance_slots():
        readings[joint] = readings[joint] + params[index] * q[robot.n_joints + joint]
    tip = casadi_fk_function(robot, "SX")(params, ca.vertcat(*readings))
    opts = {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"]}} if jit else {}
    return (
        ca.Function("tip", [xp, q], [tip], opts),
        ca.Function("tip_jac_t", [xp, q], [ca.jacobian(tip, xp).T], opts),
        ca.Function("tip_hess_w", [xp, q, w], [ca.hessian(ca.dot(w, tip), xp)[0]], opts),
    )


def symbolic_residual(problem: Problem, jit: bool = False):
    """MX symbols x (unknowns) and q (joint readings, see :func:`joint_readings`) with the
    residuals r(x, q), the objective f and its exact Hessian H.

    f(x) = phi(T(x), x) with the tips T mapped over the touches and phi the spec's objective
    written on tips (``residual_from_tips``).  H by the chain rule: Dz' (d2 phi/dz2) Dz for
    z = (T, x), Dz = dz/dx, plus the sum over touches of the tip Hessians weighted by d phi/dT:
    second derivatives of the maps are per-touch SX functions, so building H does not grow
    with the touches (CasADi's own Hessian through a map does)."""
    import casadi as ca

    tip, tip_jac_t, tip_hess_w = _touch_functions(problem, jit)
    n, k, m, width = (
        problem.n_unknowns,
        problem.n_params,
        len(problem.touches),
        _reading_width(problem),
    )
    x, q = ca.MX.sym("x", n), ca.MX.sym("q", width * m)
    Q = ca.reshape(q, width, m)

    def mapped(f, sum_output=False):  # x shared by every touch; optionally summed over touches
        return f.map(m, [True] + [False] * (f.n_in() - 1), [sum_output], {})

    tips = mapped(tip)(x[:k], Q)

    z = ca.MX.sym("z", 3 * m + n)  # (vec of tips, unknowns)
    zx = z[3 * m :]
    xp = casadi_xp()
    normals, offsets = problem.plane_state(zx[k:], xp)
    r_z = problem.residual_from_tips(ca.reshape(z[: 3 * m], 3, m), normals, offsets, xp)
    phi = 0.5 * ca.dot(r_z, r_z) + 0.5 * ca.dot(zx, ca.DM(problem.ridge) * zx)
    directions = ca.MX.sym("dz", 3 * m + n, n)
    grad = ca.gradient(phi, z)
    objective = ca.Function("phi", [z], [phi, r_z])
    curvature = ca.Function(
        "phi_curvature",
        [z, directions],
        [ca.mtimes(directions.T, ca.jtimes(grad, z, directions)), grad[: 3 * m]],
    )

    z_of_x = ca.vertcat(ca.vec(tips), x)
    dz_dx = ca.vertcat(ca.horzcat(mapped(tip_jac_t)(x[:k], Q).T, ca.MX(3 * m, n - k)), ca.MX.eye(n))
    chain, weights = curvature(z_of_x, dz_dx)
    hess = chain + ca.diagcat(
        mapped(tip_hess_w, True)(x[:k], Q, ca.reshape(weights, 3, m)), ca.MX(n - k, n - k)
    )
    f, r = objective(z_of_x)
    return x, q, r, f, hess
