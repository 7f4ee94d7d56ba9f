"""``hopfield``: the paper's Hopfield-network solver (eqs. 8–11) in torch float64.

Each outer iteration re-linearises at x (H = J, the residual Jacobian), sets the weights
``W = -(H'H + Lambda)`` and inputs ``I = -(H'r + Lambda x)``, and integrates the neuron dynamics
``d(dx)/dt = mu * (W dx + I)`` from ``dx = 0`` until the state is stable; then ``x += dx``.
The dynamics are stiff (time constants spread by the condition number of ``mu W``), so time is
measured in units of the fastest time constant and the horizon doubles until the state stops
changing.  Integrators: ``exponential`` (exact: ``matrix_exp`` of the augmented linear system,
squared to double the horizon), fixed-step ``euler`` and ``rk4`` inside their stability
intervals, and torchdiffeq's adaptive ``dopri5``.  With the optional ``sigmoid`` the neuron
outputs are ``s tanh(u / s)``; the exponential integrator then takes exponential
Rosenbrock–Euler steps, split wherever the network's energy (the quadratic model of eq. 8, its
Lyapunov function) would rise.  :meth:`Hopfield.solve_batch` solves many same-shaped problems
(Monte Carlo trials) in one batched computation per outer iteration.
"""

from __future__ import annotations

import contextlib
import importlib.util
import math
import time
from types import SimpleNamespace

import numpy as np

from planecal.models.errors import InputError
from planecal.models.problem import Problem

from .base import (Outcome, Result, Solver, Status, Step, UnsupportedProblemError, check_choice, check_positive,
                   finish, register, relinearise_batch, termination)

INTEGRATORS = ("exponential", "euler", "rk4", "dopri5")
STEP_SIZE = {"euler": 1.0, "rk4": 2.5}  # times the fastest time constant: inside each stability interval
WORK_UNIT = {"exponential": "matrix exponentials and squarings", "euler": "Euler steps",
             "rk4": "RK4 steps", "dopri5": "dopri5 right-hand-side evaluations"}
# a velocity this small, relative to the scale its input is rounded at, is rounding: stable.  That
# scale is mu (|J|'|r| + Lambda |x|), not |mu I|: near the fit's floor J'r cancels to far below
# its terms, and along exact null modes (unregularised, rank-deficient) rounding is all it holds.
VELOCITY_FLOOR = 16 * np.finfo(float).eps
NULL_RATE = 1e-12  # modes slower than this fraction of the fastest count as null: the horizon stops there
MAX_SPLITS = 8  # an exponential Rosenbrock step is halved at most this many times
_WARMED: set[str] = set()


@contextlib.contextmanager
def _one_cpu_thread(state):
    """Batches on the CPU run torch on one thread: its products of small matrices gain little
    from more, and while another process holds a core, OpenMP's waiting makes them 8-17 times
    slower (50 paper-size trials, 2 cores, one busy).  The caller's setting is restored."""
    if state.device != "cpu":
        yield
        return
    saved = state.torch.get_num_threads()
    state.torch.set_num_threads(1)
    try:
        yield
    finally:
        state.torch.set_num_threads(saved)


class _StepBudgetExceeded(Exception):
    """Raised inside the dopri5 right-hand side when the per-iteration budget is spent."""


def _matvec(M, v):
    return (M @ v.unsqueeze(-1)).squeeze(-1)


@register
class Hopfield(Solver):
    name = "hopfield"
    iteration_option = "outer_iterations"
    failure_hint = ("hopfield integrates the network only approximately at each linearisation: raise "
                    "--max-iterations (its outer_iterations) or compare with --solver lm")
    requires = ("torch",)
    supports_batch = True
    supports_device = True
    defaults = {"integrator": "exponential", "gains": "jacobi", "sigmoid": None, "outer_iterations": 10,
                "xtol": 1e-11, "ftol": 0.0, "state_tolerance": 1e-12, "max_doublings": 80,
                "max_steps": 200_000, "rtol": 1e-8, "atol": 1e-10, "device": "cpu"}

    def __init__(self, **options):
        super().__init__(**options)
        o = self.options
        check_choice(self, "integrator", INTEGRATORS)
        if o["integrator"] == "dopri5" and importlib.util.find_spec("torchdiffeq") is None:
            raise UnsupportedProblemError("integrator 'dopri5' needs torchdiffeq, which is not installed "
                                          "(pip install torchdiffeq, or use integrator='exponential')")
        if isinstance(o["gains"], str):
            if o["gains"] not in ("jacobi", "unit"):
                raise InputError(f"gains must be 'jacobi', 'unit' or an array, got {o['gains']!r}",
                                 field="hopfield.gains")
        else:
            gains = np.asarray(o["gains"], dtype=float)
            if gains.ndim != 1 or not np.all(np.isfinite(gains) & (gains > 0)):
                raise InputError("gains must be a 1-D array of positive finite values", field="hopfield.gains")
        if o["sigmoid"] is not None and not (isinstance(o["sigmoid"], (int, float)) and np.isfinite(o["sigmoid"])
                                             and o["sigmoid"] > 0):
            raise InputError(f"sigmoid (saturation scale) must be positive, got {o['sigmoid']!r}",
                             field="hopfield.sigmoid")
        tolerances = ("xtol", "ftol", "state_tolerance", "rtol", "atol")
        check_positive(self, "outer_iterations", "max_doublings", "max_steps", *tolerances,
                       integer=("outer_iterations", "max_doublings", "max_steps"), allow_zero=tolerances)
        if not (o["device"] == "cpu" or str(o["device"]).startswith("cuda")):
            raise InputError(f"device must be 'cpu' or 'cuda', got {o['device']!r}", field="hopfield.device")

    # -- public entry points -------------------------------------------------------------------
    def _setup(self, problem: Problem):
        return self._prepare([problem])

    def _solve(self, problem: Problem, state) -> Outcome:
        return self._run([problem], state)[0]

    def solve_batch(self, problems: list[Problem]) -> list[Result]:
        """Solve same-shaped problems (same formulation, free set and sizes) in one batched run.
        Each Result carries an equal share of the batch's setup and solve time; ``info['batch']``
        holds the totals."""
        if not problems:
            return []
        for problem in problems:
            reason = self.unsupported_reason(problem)
            if reason:
                raise UnsupportedProblemError(reason)
        first = problems[0]
        shape = lambda p: (p.formulation, tuple(p.unknown_names), p.n_residuals)  # noqa: E731
        mismatched = [i for i, p in enumerate(problems) if shape(p) != shape(first)]
        if mismatched:
            raise InputError(f"solve_batch needs problems of one shape (formulation, unknowns, residual "
                             f"count); problem {mismatched[0]} differs from problem 0", field="problems")
        start = time.perf_counter()
        state = self._prepare(problems)
        setup_done = time.perf_counter()
        with _one_cpu_thread(state):
            outcomes = self._run(problems, state)
        solve_done = time.perf_counter()
        setup, solve, size = setup_done - start, solve_done - setup_done, len(problems)
        results = []
        for problem, outcome in zip(problems, outcomes):  # the loop's history ends at the cost of x
            outcome.info["batch"] = {"size": size, "setup_time": setup, "solve_time": solve}
            results.append(finish(self.name, problem, outcome, setup / size, solve / size,
                                  costs=(outcome.history[-1], outcome.history[0])))
        return results

    # -- setup ---------------------------------------------------------------------------------
    def _prepare(self, problems: list[Problem]):
        import torch

        device = self.options["device"]
        if device != "cpu" and not torch.cuda.is_available():
            raise UnsupportedProblemError(f"device {device!r} requested but torch sees no CUDA device")
        gains = self.options["gains"]
        if not isinstance(gains, str) and len(gains) != problems[0].n_unknowns:
            raise InputError(f"gains has {len(gains)} entries for {problems[0].n_unknowns} unknowns", field="gains")
        odeint = None
        if self.options["integrator"] == "dopri5":
            from torchdiffeq import odeint
        if device not in _WARMED:  # first kernels on a device load libraries: time it as setup
            a = torch.eye(3, dtype=torch.float64, device=device)[None]
            torch.linalg.matrix_exp(-a), torch.linalg.eigvalsh(a), torch.linalg.solve_ex(a, a[..., 0])
            _WARMED.add(device)
        return SimpleNamespace(torch=torch, device=device, odeint=odeint)

    # -- the outer re-linearisation loop: the shared one, a batch of networks per step -----------
    def _run(self, problems: list[Problem], state) -> list[Outcome]:
        o = self.options
        ridge = np.stack([p.ridge for p in problems])
        keys = ("inner_steps", "inner_stable", "equilibrium_distance", "stiffness")
        info = [{"integrator": o["integrator"], "inner_step_unit": WORK_UNIT[o["integrator"]],
                 **{key: [] for key in keys}} for _ in problems]

        def step(idx, X, R, J):
            dx, inner = self._network_step(state.torch, state, np.stack(J), np.stack(R), ridge[idx], X)
            for k, b in enumerate(idx):
                for key in keys:
                    info[b][key].append(inner[key][k])
            return [Step(d, settled=stable) for d, stable in zip(dx, inner["inner_stable"])]

        outcomes = relinearise_batch(problems, step, max_iterations=o["outer_iterations"], xtol=o["xtol"],
                                     ftol=o["ftol"])
        for outcome, extra in zip(outcomes, info):
            outcome.info.update(extra)
            if outcome.status is Status.MAX_ITERATIONS:
                outcome.message = termination("max_iterations", f"{extra['inner_stable'].count(False)} ended before "
                                              "the network was stable", iterations=o["outer_iterations"])[1]
        return outcomes

    def _network_step(self, torch, state, J, r, ridge, x):
        """The stable state of each network built at (J, r) and its distance from the direct solve."""
        dev = state.device
        Jt, rt = torch.from_numpy(J).to(dev), torch.from_numpy(r).to(dev)
        lam, xt = torch.from_numpy(ridge).to(dev), torch.from_numpy(x).to(dev)
        A = Jt.mT @ Jt + torch.diag_embed(lam)  # -W
        I = -(_matvec(Jt.mT, rt) + lam * xt)
        rounding_scale = _matvec(Jt.abs().mT, rt.abs()) + lam * xt.abs()
        mu = self._gains(torch, A)
        root = mu.sqrt()
        eig = torch.linalg.eigvalsh(root[:, :, None] * A * root[:, None, :])  # spectrum of -mu W
        rho = eig[:, -1].clamp_min(torch.finfo(A.dtype).tiny)
        mu_n = mu / rho[:, None]  # time in units of the fastest time constant
        M, c = -mu_n[:, :, None] * A, mu_n * I
        rates = eig / rho[:, None]
        # null modes never settle: the horizon is set by the slowest mode that is not null
        slowest = torch.where(rates >= NULL_RATE, rates, torch.inf).amin(dim=1)
        horizon = 2 * math.log(1 / max(self.options["state_tolerance"], np.finfo(float).eps)) / slowest
        growing = (-eig[:, 0] / rho).clamp_min(0)  # rounding makes null modes grow: stop before e-fold
        horizon = torch.where(growing > 0, torch.minimum(horizon, 1 / growing), horizon)
        floor = VELOCITY_FLOOR * torch.linalg.vector_norm(mu_n * rounding_scale, dim=1)
        dx, work, stable = self._integrate(torch, state, A, I, M, c, mu_n.sqrt(), horizon, floor)
        direct, failed = torch.linalg.solve_ex(A, I)  # W dx = -I
        distance = torch.linalg.vector_norm(dx - direct, dim=1) / torch.linalg.vector_norm(direct, dim=1)
        distance = torch.where(failed == 0, distance, torch.nan)
        stiffness = rho / eig[:, 0]
        return dx.cpu().numpy(), {"inner_steps": work.tolist(), "inner_stable": stable.tolist(),
                                  "equilibrium_distance": distance.tolist(), "stiffness": stiffness.tolist()}

    def _gains(self, torch, A):
        gains = self.options["gains"]
        if isinstance(gains, str) and gains == "unit":
            return torch.ones(A.shape[:2], dtype=A.dtype, device=A.device)
        if isinstance(gains, str) and gains == "jacobi":
            d = torch.diagonal(A, dim1=1, dim2=2)
            return 1.0 / d.clamp_min(1e-12 * d.amax(dim=1, keepdim=True).clamp_min(torch.finfo(A.dtype).tiny))
        return torch.as_tensor(np.asarray(gains, dtype=float), device=A.device).expand(A.shape[:2]).clone()

    # -- inner integration: one driver, one `advance` per integrator ---------------------------
    def _integrate(self, torch, state, A, I, M, c, R, horizon, floor):
        """Integrate du/dtau = M g(u) + c from u = 0 over horizons 1, 2, 4, ... until the output
        g(u) stops changing (or its velocity is rounding); stable members stay frozen.  A member
        whose horizon passes ``horizon`` (twice the time its slowest mode needs to settle) stops
        there unstable: its network is numerically singular, with no stable state to reach."""
        o = self.options
        s = o["sigmoid"]
        g = (lambda u: u) if s is None else (lambda u: s * torch.tanh(u / s))
        advance = self._advance(torch, state, A, I, M, c, R, g)
        size = c.shape[0]
        u = torch.zeros_like(c)
        v = g(u)
        work = torch.zeros(size, dtype=torch.int64, device=c.device)
        active = torch.ones(size, dtype=torch.bool, device=c.device)
        stable = torch.zeros_like(active)
        # an adaptive integrator cannot resolve changes below its own relative tolerance
        tolerance = max(o["state_tolerance"], o["rtol"]) if o["integrator"] == "dopri5" else o["state_tolerance"]
        tau, chunk = 0.0, 1.0
        for _ in range(o["max_doublings"] + 1):
            budget = o["max_steps"] - int(work[active].max())
            stepped = advance(u, tau, chunk, active, budget)
            if stepped is None:
                break
            u_new, cost = stepped
            v_new = g(u_new)
            change = torch.linalg.vector_norm(v_new - v, dim=1)
            velocity = torch.linalg.vector_norm(_matvec(M, v_new) + c, dim=1)
            done = (change <= tolerance * torch.linalg.vector_norm(v_new, dim=1)) | (
                velocity <= floor)
            u = torch.where(active[:, None], u_new, u)
            v = g(u)
            work += cost * active
            stable |= active & done
            tau, chunk = tau + chunk, tau + chunk
            active &= ~done & (horizon > tau)
            if not bool(active.any()):
                break
        return v, work, stable

    def _advance(self, torch, state, A, I, M, c, R, g):
        """``advance(u, tau, h, active, budget) -> (u at tau + h, work per member)`` or None when
        the step budget would be exceeded.  ``R = sqrt(mu)``: in w = u / R the linear network is
        symmetric, dw/dtau = -R A R w + R I, which keeps its matrix exponential accurate."""
        method, n = self.options["integrator"], c.shape[1]
        rhs = lambda u: _matvec(M, g(u)) + c  # noqa: E731
        if method == "exponential" and self.options["sigmoid"] is None:
            aug = M.new_zeros(M.shape[0], n + 1, n + 1)
            beta = torch.linalg.vector_norm(R * I, dim=1, keepdim=True).clamp_min(torch.finfo(I.dtype).tiny)
            # unit input column: the augmented matrix keeps a small norm, so matrix_exp stays cheap
            aug[:, :n, :n], aug[:, :n, n] = -(R[:, :, None] * A * R[:, None, :]), R * I / beta
            held = {"E": None, "h": 1.0}

            def advance(u, tau, h, active, budget):
                work = 0
                if held["E"] is None:
                    held["E"], work = torch.linalg.matrix_exp(aug), 1
                while held["h"] < h:  # E(2h) = E(h)^2: doubling the horizon is one product
                    held["E"], held["h"], work = held["E"] @ held["E"], 2 * held["h"], work + 1
                E = held["E"]
                return R * (_matvec(E[:, :n, :n], u / R) + beta * E[:, :n, n]), work
            return advance
        if method == "exponential":
            return lambda u, tau, h, active, budget: self._rosenbrock(torch, u, h, active, A, I, M, c, g)
        if method in STEP_SIZE:
            def advance(u, tau, h, active, budget):
                steps = max(1, math.ceil(h / STEP_SIZE[method]))
                if steps > budget:
                    return None
                dt = h / steps
                for _ in range(steps):
                    k1 = rhs(u)
                    if method == "euler":
                        u = u + dt * k1
                        continue
                    k2 = rhs(u + 0.5 * dt * k1)
                    k3 = rhs(u + 0.5 * dt * k2)
                    k4 = rhs(u + dt * k3)
                    u = u + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
                return u, steps
            return advance

        def advance(u, tau, h, active, budget):
            calls = [0]

            def field(t, y):
                calls[0] += 1
                if calls[0] > budget:
                    raise _StepBudgetExceeded
                return torch.where(active[:, None], rhs(y), 0.0)
            times = torch.tensor([tau, tau + h], dtype=c.dtype, device=c.device)
            atol = self.options["atol"] * torch.linalg.vector_norm(c, dim=1, keepdim=True)  # relative to the first step
            try:
                y = state.odeint(field, u, times, rtol=self.options["rtol"], atol=atol, method="dopri5")[-1]
            except _StepBudgetExceeded:
                return None
            return y, calls[0]
        return advance

    def _rosenbrock(self, torch, u, h, active, A, I, M, c, g):
        """Exponential Rosenbrock–Euler over h for the sigmoid network; members whose energy
        0.5 v'(-W)v - I'v would rise retry with the step split in 2, 4, ... pieces."""
        s, n = self.options["sigmoid"], c.shape[1]

        def energy(v):
            quad, lin = 0.5 * (v * _matvec(A, v)).sum(1), (I * v).sum(1)
            return quad - lin, 64 * torch.finfo(v.dtype).eps * (quad.abs() + lin.abs())

        def step(u, dt):
            v = g(u)
            aug = M.new_zeros(M.shape[0], n + 1, n + 1)
            aug[:, :n, :n] = M * (1 - (v / s) ** 2)[:, None, :]
            aug[:, :n, n] = _matvec(M, v) + c
            return u + torch.linalg.matrix_exp(aug * dt)[:, :n, n]

        out, work, todo = u.clone(), torch.zeros(u.shape[0], dtype=torch.int64, device=u.device), active.clone()
        for split in range(MAX_SPLITS + 1):
            pieces, trial, ok = 2 ** split, u, todo.clone()
            for _ in range(pieces):
                nxt = step(trial, h / pieces)
                (e_old, slack), (e_new, _) = energy(g(trial)), energy(g(nxt))
                ok &= e_new <= e_old + slack
                trial = nxt
            work += todo * pieces
            accept = (todo & ok) if split < MAX_SPLITS else todo
            out = torch.where(accept[:, None], trial, out)
            todo &= ~accept
            if not bool(todo.any()):
                break
        return out, work
