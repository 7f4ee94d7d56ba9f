"""``ipopt``: CasADi + Ipopt on any formulation, with exact derivatives of a symbolic FK.

The forward kinematics of one configuration is an SX function (``casadi_fk_function``); it is
``map``-ped over the touches inside an MX graph whose node count does not grow with the touches
(the joint readings enter as the NLP's parameter).  The objective is the spec's
``0.5 r'r + 0.5 x' Lambda x`` with the residuals built by the problem's own generic code; box
bounds come from the problem.  The exact Hessian is assembled by the chain rule from per-touch
SX derivatives (see :func:`symbolic_residual`): CasADi's own Hessian through a map costs setup
time linear in the touches and is ~10x slower to evaluate.  The Hessian dominates the solve;
``jit=True`` compiles the per-touch functions with the system C compiler (about a second more
setup, independent of the touch count, for ~3x faster solves at 12 000 touches).
"""

from __future__ import annotations

import numpy as np

from planecal.models.problem import Problem, casadi_xp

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
HESSIANS = ("exact", "limited-memory")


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
    failure_hint = "ipopt's log (its status in the message above) names the step that failed; compare with --solver lm"
    defaults = {"hessian": "exact", "max_iterations": 200, "tol": 1e-10, "jit": False}

    def __init__(self, **options):
        super().__init__(**options)
        check_choice(self, "hessian", HESSIANS)
        check_positive(self, "max_iterations", "tol", integer=("max_iterations",))
        check_flags(self, "jit")

    def _setup(self, problem: Problem):
        import casadi as ca

        x, q, _, f, hess = symbolic_residual(problem, self.options["jit"])
        objective = ca.Function("objective", [x, q], [f])
        opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.max_iter": int(self.options["max_iterations"]), "ipopt.tol": float(self.options["tol"]),
                "ipopt.hessian_approximation": self.options["hessian"],
                "ipopt.honor_original_bounds": "yes"}  # Ipopt relaxes bounds by 1e-8 internally
        nodes = objective.n_nodes()
        if self.options["hessian"] == "exact":
            weight, no_constraints = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", 0)
            opts["hess_lag"] = ca.Function("nlp_hess_l", [x, q, weight, no_constraints], [ca.triu(weight * hess)])
            nodes += opts["hess_lag"].n_nodes()
        solver = ca.nlpsol("planecal_ipopt", "ipopt", {"x": x, "p": q, "f": f}, opts)
        return {"solver": solver, "graph_nodes": nodes}

    def _solve(self, problem: Problem, state) -> Outcome:
        n = problem.n_unknowns
        lower, upper = problem.bounds or (np.full(n, -np.inf), np.full(n, np.inf))
        solution = state["solver"](x0=problem.x0, p=joint_readings(problem), lbx=lower, ubx=upper)
        stats = state["solver"].stats()
        status, message = ipopt_status(stats["return_status"])
        history = list(stats.get("iterations", {}).get("obj", []))
        info = {"return_status": stats["return_status"], "graph_nodes": state["graph_nodes"],
                "hessian": self.options["hessian"], "function_evaluations": int(stats.get("n_call_nlp_f", 0))}
        return Outcome(np.array(solution["x"]).ravel(), status, message, int(stats["iter_count"]), history, info)


def joint_readings(problem: Problem) -> np.ndarray:
    """The touches' joint readings as the NLP parameter: (n_joints, m) stacked column by column."""
    return problem.touches.q.ravel()


def _touch_functions(problem: Problem, jit: bool = False):
    """SX functions of one touch in the free-parameter unknowns: its tip, the tip's Jacobian
    (transposed, n_params x 3) and the Hessian of w . tip for a weight w (n_params x n_params);
    ``jit`` compiles them with the system C compiler."""
    import casadi as ca

    from planecal.models.kinematics import casadi_fk_function

    k = problem.n_params
    xp, q, w = ca.SX.sym("xp", k), ca.SX.sym("q", problem.robot.n_joints), ca.SX.sym("w", 3)
    select = np.zeros((problem.p0.size, k))
    select[problem.free_index, np.arange(k)] = problem.param_scale
    tip = casadi_fk_function(problem.robot, "SX")(ca.DM(problem.p0) + ca.mtimes(ca.DM(select), xp), q)
    opts = {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"]}} if jit else {}
    return (ca.Function("tip", [xp, q], [tip], opts),
            ca.Function("tip_jac_t", [xp, q], [ca.jacobian(tip, xp).T], opts),
            ca.Function("tip_hess_w", [xp, q, w], [ca.hessian(ca.dot(w, tip), xp)[0]], opts))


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
    n, k, m, n_joints = problem.n_unknowns, problem.n_params, len(problem.touches), problem.robot.n_joints
    x, q = ca.MX.sym("x", n), ca.MX.sym("q", n_joints * m)
    Q = ca.reshape(q, n_joints, m)

    def mapped(f, sum_output=False):  # x shared by every touch; optionally summed over touches
        return f.map(m, [True] + [False] * (f.n_in() - 1), [sum_output], {})

    tips = mapped(tip)(x[:k], Q)

    z = ca.MX.sym("z", 3 * m + n)  # (vec of tips, unknowns)
    zx = z[3 * m:]
    xp = casadi_xp()
    normals, offsets = problem.plane_state(zx[k:], xp)
    r_z = problem.residual_from_tips(ca.reshape(z[:3 * m], 3, m), normals, offsets, xp)
    phi = 0.5 * ca.dot(r_z, r_z) + 0.5 * ca.dot(zx, ca.DM(problem.ridge) * zx)
    directions = ca.MX.sym("dz", 3 * m + n, n)
    grad = ca.gradient(phi, z)
    objective = ca.Function("phi", [z], [phi, r_z])
    curvature = ca.Function("phi_curvature", [z, directions],
                            [ca.mtimes(directions.T, ca.jtimes(grad, z, directions)), grad[:3 * m]])

    z_of_x = ca.vertcat(ca.vec(tips), x)
    dz_dx = ca.vertcat(ca.horzcat(mapped(tip_jac_t)(x[:k], Q).T, ca.MX(3 * m, n - k)), ca.MX.eye(n))
    chain, weights = curvature(z_of_x, dz_dx)
    hess = chain + ca.diagcat(mapped(tip_hess_w, True)(x[:k], Q, ca.reshape(weights, 3, m)), ca.MX(n - k, n - k))
    f, r = objective(z_of_x)
    return x, q, r, f, hess
