"""``hopfield``: the paper's Hopfield-network solver (eqs. 8–11) in torch float64.

Each outer iteration re-linearises at x (H = J, the residual Jacobian), sets the weights
``W = -(H'H + Lambda)`` and inputs ``I = -(H'r + Lambda x)``, and integrates the neuron dynamics
``d(dx)/dt = mu * (W dx + I)`` from ``dx = 0`` until the state is stable; then ``x += dx``.

A deliberate deviation from the paper: its eq. 8 has ``I = -H'r``, so Lambda damps each step dx
and, read literally, lets the link lengths collapse at small Lambda; here Lambda pulls the *total*
deviation x + dx toward nominal, the spec's objective that every back-end minimises.

The dynamics are stiff (time constants spread by the condition number of ``mu W``), so time is
counted in units of the fastest time constant and the horizon doubles until the state settles.
Integrators: ``exponential`` (the default: the exact flow by ``matrix_exp``, squared to jump 2^k
time constants at once), ``implicit`` (extrapolated backward Euler with step-doubling error
control: L-stable, its steps grow with the slowest live time constant), fixed-step ``euler`` and
``rk4`` (inside their stability intervals) and torchdiffeq's adaptive ``dopri5``.  With the
optional ``sigmoid`` the outputs are ``s tanh(u / s)`` (exponential Rosenbrock–Euler steps, split
wherever the network's energy would rise).  :meth:`Hopfield.solve_batch` solves many same-shaped
problems in one batched computation per outer iteration.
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

from .base import (
    Outcome,
    Result,
    Solver,
    Status,
    Step,
    UnsupportedProblemError,
    check_batch,
    check_choice,
    check_positive,
    finish_batch,
    register,
    relinearise_batch,
    termination,
)
from .hopfield_integrators import advancer, matvec

INTEGRATORS = ("exponential", "euler", "rk4", "dopri5", "implicit")
WORK_UNIT = {
    "exponential": "matrix exponentials and squarings",
    "euler": "Euler steps",
    "rk4": "RK4 steps",
    "dopri5": "dopri5 right-hand-side evaluations",
    "implicit": "extrapolated backward-Euler steps (3 linear solves each)",
}
# a velocity this small, relative to the scale its input is rounded at, is rounding: stable.  That
# scale is mu (|J|'|r| + Lambda |x|), not |mu I|: near the fit's floor J'r cancels to far below
# its terms, and along exact null modes (unregularised, rank-deficient) rounding is all it holds.
VELOCITY_FLOOR = 16 * np.finfo(float).eps
NULL_RATE = (
    1e-12  # modes slower than this fraction of the fastest count as null: the horizon stops there
)
_WARMED: set[str] = set()


@contextlib.contextmanager
def _one_cpu_thread(state):
    """Solves on the CPU, single or batched, run torch on one thread: its products of small
    matrices gain little from more, and while another process holds a core, OpenMP's waiting
    makes them several times slower.  The caller's setting is restored."""
    if state.device != "cpu":
        yield
        return
    saved = state.torch.get_num_threads()
    state.torch.set_num_threads(1)
    try:
        yield
    finally:
        state.torch.set_num_threads(saved)


@register
class Hopfield(Solver):
    name = "hopfield"
    iteration_option = "outer_iterations"
    failure_hint = (
        "hopfield integrates the network only approximately at each linearisation: raise "
        "`max_iterations` (its outer_iterations) or compare with `solver='lm'`"
    )
    requires = ("torch",)
    supports_batch = True
    supports_device = True
    defaults = {
        "integrator": "exponential",
        "gains": "jacobi",
        "sigmoid": None,
        "outer_iterations": 50,
        "xtol": 1e-11,
        "ftol": 0.0,
        "state_tolerance": 1e-12,
        "max_doublings": 80,
        "max_steps": 200_000,
        "rtol": 1e-8,
        "atol": 1e-10,
        "step_rtol": 1e-3,
        "device": "cpu",
    }

    def __init__(self, **options):
        super().__init__(**options)
        o = self.options
        check_choice(self, "integrator", INTEGRATORS)
        if o["integrator"] == "implicit" and o["sigmoid"] is not None:
            raise InputError(
                "the implicit integrator steps the linear network; use integrator='exponential' "
                "with a sigmoid",
                field="hopfield.integrator",
            )
        if o["integrator"] == "dopri5" and importlib.util.find_spec("torchdiffeq") is None:
            raise UnsupportedProblemError(
                "integrator 'dopri5' needs torchdiffeq, which is not installed "
                "(pip install torchdiffeq, or use integrator='exponential')"
            )
        if isinstance(o["gains"], str):
            if o["gains"] not in ("jacobi", "unit"):
                raise InputError(
                    f"gains must be 'jacobi', 'unit' or an array, got {o['gains']!r}",
                    field="hopfield.gains",
                )
        else:
            gains = np.asarray(o["gains"], dtype=float)
            if gains.ndim != 1 or not np.all(np.isfinite(gains) & (gains > 0)):
                raise InputError(
                    "gains must be a 1-D array of positive finite values", field="hopfield.gains"
                )
        if o["sigmoid"] is not None and not (
            isinstance(o["sigmoid"], (int, float))
            and np.isfinite(o["sigmoid"])
            and o["sigmoid"] > 0
        ):
            raise InputError(
                f"sigmoid (saturation scale) must be positive, got {o['sigmoid']!r}",
                field="hopfield.sigmoid",
            )
        tolerances = ("xtol", "ftol", "state_tolerance", "rtol", "atol", "step_rtol")
        check_positive(
            self,
            "outer_iterations",
            "max_doublings",
            "max_steps",
            *tolerances,
            integer=("outer_iterations", "max_doublings", "max_steps"),
            allow_zero=tolerances,
        )
        if not (o["device"] == "cpu" or str(o["device"]).startswith("cuda")):
            raise InputError(
                f"device must be 'cpu' or 'cuda', got {o['device']!r}", field="hopfield.device"
            )

    # -- public entry points -------------------------------------------------------------------
    def _setup(self, problem: Problem):
        return self._prepare([problem])

    def _solve(self, problem: Problem, state) -> Outcome:
        with _one_cpu_thread(state):
            return self._run([problem], state)[0]

    def solve_batch(self, problems: list[Problem]) -> list[Result]:
        """Solve same-shaped problems (same formulation, free set and sizes) in one batched run.
        Each Result carries an equal share of the batch's setup and solve time; ``info['batch']``
        holds the totals."""
        check_batch(self, problems)
        if not problems:
            return []
        start = time.perf_counter()
        state = self._prepare(problems)
        setup_done = time.perf_counter()
        with _one_cpu_thread(state):
            outcomes = self._run(problems, state)
        return finish_batch(
            self, problems, outcomes, setup_done - start, time.perf_counter() - setup_done
        )

    # -- setup ---------------------------------------------------------------------------------
    def _prepare(self, problems: list[Problem]):
        import torch

        device = self.options["device"]
        if device != "cpu" and not torch.cuda.is_available():
            raise UnsupportedProblemError(
                f"device {device!r} requested but torch sees no CUDA device"
            )
        gains = self.options["gains"]
        if not isinstance(gains, str) and len(gains) != problems[0].n_unknowns:
            raise InputError(
                f"gains has {len(gains)} entries for {problems[0].n_unknowns} unknowns",
                field="gains",
            )
        odeint = None
        if self.options["integrator"] == "dopri5":
            from torchdiffeq import odeint
        if device not in _WARMED:  # first kernels on a device load libraries: time it as setup
            a = torch.eye(3, dtype=torch.float64, device=device)[None]
            (
                torch.linalg.matrix_exp(-a),
                torch.linalg.eigvalsh(a),
                torch.linalg.solve_ex(a, a[..., 0]),
            )
            _WARMED.add(device)
        return SimpleNamespace(torch=torch, device=device, odeint=odeint)

    # -- the outer re-linearisation loop: the shared one, a batch of networks per step -----------
    def _run(self, problems: list[Problem], state) -> list[Outcome]:
        o = self.options
        ridge = np.stack([p.ridge for p in problems])
        keys = ("inner_steps", "inner_stable", "equilibrium_distance", "stiffness", "network_time")
        info = [
            {
                "integrator": o["integrator"],
                "inner_step_unit": WORK_UNIT[o["integrator"]],
                **{key: [] for key in keys},
            }
            for _ in problems
        ]

        def step(idx, X, R, J):
            dx, inner = self._network_step(
                state.torch, state, np.stack(J), np.stack(R), ridge[idx], X
            )
            for k, b in enumerate(idx):
                for key in keys:
                    info[b][key].append(inner[key][k])
            return [Step(d, settled=stable) for d, stable in zip(dx, inner["inner_stable"])]

        outcomes = relinearise_batch(
            problems, step, max_iterations=o["outer_iterations"], xtol=o["xtol"], ftol=o["ftol"]
        )
        for outcome, extra in zip(outcomes, info):
            outcome.info.update(extra)
            if outcome.status is Status.MAX_ITERATIONS:
                outcome.message = termination(
                    "max_iterations",
                    f"{extra['inner_stable'].count(False)} ended before the network was stable",
                    iterations=o["outer_iterations"],
                )[1]
        return outcomes

    def _network_step(self, torch, state, J, r, ridge, x):
        """The stable state of each network built at
        (J, r) and its distance from the direct solve."""
        dev = state.device
        Jt, rt = torch.from_numpy(J).to(dev), torch.from_numpy(r).to(dev)
        lam, xt = torch.from_numpy(ridge).to(dev), torch.from_numpy(x).to(dev)
        A = Jt.mT @ Jt + torch.diag_embed(lam)  # -W
        inputs = -(matvec(Jt.mT, rt) + lam * xt)
        rounding_scale = matvec(Jt.abs().mT, rt.abs()) + lam * xt.abs()
        mu = self._gains(torch, A)
        root = mu.sqrt()
        eig = torch.linalg.eigvalsh(root[:, :, None] * A * root[:, None, :])  # spectrum of -mu W
        rho = eig[:, -1].clamp_min(torch.finfo(A.dtype).tiny)
        mu_n = mu / rho[:, None]  # time in units of the fastest time constant
        M, c = -mu_n[:, :, None] * A, mu_n * inputs
        rates = eig / rho[:, None]
        # null modes never settle: the horizon is set by the slowest mode that is not null
        slowest = torch.where(rates >= NULL_RATE, rates, torch.inf).amin(dim=1)
        horizon = (
            2 * math.log(1 / max(self.options["state_tolerance"], np.finfo(float).eps)) / slowest
        )
        growing = (-eig[:, 0] / rho).clamp_min(
            0
        )  # rounding makes null modes grow: stop before e-fold
        horizon = torch.where(growing > 0, torch.minimum(horizon, 1 / growing), horizon)
        floor = VELOCITY_FLOOR * torch.linalg.vector_norm(mu_n * rounding_scale, dim=1)
        dx, work, stable, reached = self._integrate(
            torch, state, A, inputs, M, c, mu_n.sqrt(), horizon, floor
        )
        direct, failed = torch.linalg.solve_ex(A, inputs)  # W dx = -I
        distance = torch.linalg.vector_norm(dx - direct, dim=1) / torch.linalg.vector_norm(
            direct, dim=1
        )
        distance = torch.where(failed == 0, distance, torch.nan)
        stiffness = rho / eig[:, 0]
        return dx.cpu().numpy(), {
            "inner_steps": work.tolist(),
            "inner_stable": stable.tolist(),
            "equilibrium_distance": distance.tolist(),
            "stiffness": stiffness.tolist(),
            "network_time": reached.tolist(),
        }

    def _gains(self, torch, A):
        gains = self.options["gains"]
        if isinstance(gains, str) and gains == "unit":
            return torch.ones(A.shape[:2], dtype=A.dtype, device=A.device)
        if isinstance(gains, str) and gains == "jacobi":
            d = torch.diagonal(A, dim1=1, dim2=2)
            return 1.0 / d.clamp_min(
                1e-12 * d.amax(dim=1, keepdim=True).clamp_min(torch.finfo(A.dtype).tiny)
            )
        return (
            torch.as_tensor(np.asarray(gains, dtype=float), device=A.device)
            .expand(A.shape[:2])
            .clone()
        )

    # -- inner integration: one driver, one `advance` per integrator ---------------------------
    def _integrate(self, torch, state, A, inputs, M, c, R, horizon, floor):
        """Integrate du/dtau = M g(u) + c from u = 0 over horizons 1, 2, 4, ... until the output
        g(u) stops changing (or its velocity is rounding); stable members stay frozen.  Returns
        the outputs, the work, which members are stable, and the network time (in fastest time
        constants) each was integrated to.  A member
        whose horizon passes ``horizon`` (twice the time its slowest mode needs to settle) stops
        there unstable: its network is numerically singular, with no stable state to reach."""
        o = self.options
        s = o["sigmoid"]
        g = (lambda u: u) if s is None else (lambda u: s * torch.tanh(u / s))
        advance = advancer(o, torch, state, A, inputs, M, c, R, g)
        size = c.shape[0]
        u = torch.zeros_like(c)
        v = g(u)
        work = torch.zeros(size, dtype=torch.int64, device=c.device)
        active = torch.ones(size, dtype=torch.bool, device=c.device)
        stable = torch.zeros_like(active)
        # an adaptive integrator cannot resolve changes below its own relative tolerance
        tolerance = (
            max(o["state_tolerance"], o["rtol"])
            if o["integrator"] == "dopri5"
            else o["state_tolerance"]
        )
        tau, chunk = 0.0, 1.0
        reached = torch.zeros(
            size, dtype=c.dtype, device=c.device
        )  # network time integrated, per member
        for _ in range(o["max_doublings"] + 1):
            budget = o["max_steps"] - int(work[active].max())
            stepped = advance(u, tau, chunk, active, budget)
            if stepped is None:
                break
            u_new, cost = stepped
            v_new = g(u_new)
            change = torch.linalg.vector_norm(v_new - v, dim=1)
            velocity = torch.linalg.vector_norm(matvec(M, v_new) + c, dim=1)
            done = (change <= tolerance * torch.linalg.vector_norm(v_new, dim=1)) | (
                velocity <= floor
            )
            u = torch.where(active[:, None], u_new, u)
            v = g(u)
            work += cost * active
            stable |= active & done
            reached = torch.where(active, tau + chunk, reached)
            tau, chunk = tau + chunk, tau + chunk
            active &= ~done & (horizon > tau)
            if not bool(active.any()):
                break
        return v, work, stable, reached
