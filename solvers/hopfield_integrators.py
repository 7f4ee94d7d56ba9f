"""The inner integrators of the Hopfield network (:mod:`.hopfield`): for each integrator an
``advance(u, tau, h, active, budget)`` that carries the neuron states u of a batch of networks
du/dtau = M g(u) + c over one horizon step h, with its work per member."""

from __future__ import annotations

import math

STEP_SIZE = {
    "euler": 1.0,
    "rk4": 2.5,
}  # times the fastest time constant: inside each stability interval
MAX_SPLITS = 8  # an exponential Rosenbrock step is halved at most this many times


class _StepBudgetExceeded(Exception):
    """Raised inside the dopri5 right-hand side when the per-iteration budget is spent."""


def matvec(M, v):
    return (M @ v.unsqueeze(-1)).squeeze(-1)


def advancer(options, torch, state, A, inputs, M, c, R, g):
    """``advance(u, tau, h, active, budget) -> (u at tau + h, work per member)`` or None when
    the step budget would be exceeded.  ``R = sqrt(mu)``: in w = u / R the linear network is
    symmetric, dw/dtau = -R A R w + R I, which keeps its matrix exponential accurate."""
    method, n = options["integrator"], c.shape[1]

    def rhs(u):
        return matvec(M, g(u)) + c

    if method == "exponential" and options["sigmoid"] is None:
        aug = M.new_zeros(M.shape[0], n + 1, n + 1)
        beta = torch.linalg.vector_norm(R * inputs, dim=1, keepdim=True).clamp_min(
            torch.finfo(inputs.dtype).tiny
        )
        # unit input column: the augmented matrix keeps a small norm, so matrix_exp stays cheap
        aug[:, :n, :n], aug[:, :n, n] = -(R[:, :, None] * A * R[:, None, :]), R * inputs / beta
        held = {"E": None, "h": 1.0}

        def advance(u, tau, h, active, budget):
            work = 0
            if held["E"] is None:
                held["E"], work = torch.linalg.matrix_exp(aug), 1
            while held["h"] < h:  # E(2h) = E(h)^2: doubling the horizon is one product
                held["E"], held["h"], work = held["E"] @ held["E"], 2 * held["h"], work + 1
            E = held["E"]
            return R * (matvec(E[:, :n, :n], u / R) + beta * E[:, :n, n]), work

        return advance
    if method == "exponential":
        return lambda u, tau, h, active, budget: rosenbrock(
            options, torch, u, h, active, A, inputs, M, c, g
        )
    if method == "implicit":
        return implicit(options, torch, M, c)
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
        atol = options["atol"] * torch.linalg.vector_norm(
            c, dim=1, keepdim=True
        )  # relative to the first step
        try:
            y = state.odeint(field, u, times, rtol=options["rtol"], atol=atol, method="dopri5")[-1]
        except _StepBudgetExceeded:
            return None
        return y, calls[0]

    return advance


def implicit(options, torch, M, c):
    """Extrapolated backward Euler on the linear network du/dtau = M u + c, one step size per
    member: a step of dt is compared with two of dt/2 (their difference estimates the local
    error) and 2 (two halves) - (one step) taken, second order; accepted where the estimate is
    within step_rtol |u| + atol |c|, dt then changing by 0.9 / error^(1/3), at most 4 times.
    L-stable, so the fast modes never limit the step, only the accuracy of the live ones; the
    stable state is the method's exact fixed point (M u + c = 0) whatever the step, so the
    transient needs only a circuit simulator's accuracy (step_rtol 1e-3, SPICE's reltol)."""
    o = options
    eye = torch.eye(c.shape[1], dtype=c.dtype, device=c.device)
    held = {"dt": torch.full(c.shape[:1], 1.0, dtype=c.dtype, device=c.device)}

    def solve(u, dt):
        return torch.linalg.solve(eye - dt[:, None, None] * M, u + dt[:, None] * c)

    def advance(u, tau, h, active, budget):
        left = torch.where(active, torch.full_like(held["dt"], h), 0.0)
        work = torch.zeros(c.shape[0], dtype=torch.int64, device=c.device)
        scale = o["atol"] * torch.linalg.vector_norm(c, dim=1)
        while bool((left > 0).any()):
            if int(work.max()) >= budget:
                return None
            moving = left > 0
            dt = torch.where(moving, torch.minimum(held["dt"], left), 0.0)
            whole, half = solve(u, dt), solve(solve(u, dt / 2), dt / 2)
            extrapolated = 2 * half - whole  # second order, and still L-stable
            error = torch.linalg.vector_norm(half - whole, dim=1) / (
                o["step_rtol"] * torch.linalg.vector_norm(extrapolated, dim=1) + scale
            )
            accept = moving & (error <= 1)
            u = torch.where(accept[:, None], extrapolated, u)
            left = torch.where(accept, left - dt, left)
            factor = (0.9 / error.clamp_min(1e-12) ** (1 / 3)).clamp(0.2, 4.0)
            held["dt"] = torch.where(moving, dt * factor, held["dt"])
            work += moving
        return u, work

    return advance


def rosenbrock(options, torch, u, h, active, A, inputs, M, c, g):
    """Exponential Rosenbrock–Euler over h for the sigmoid network; members whose energy
    0.5 v'(-W)v - I'v would rise retry with the step split in 2, 4, ... pieces."""
    s, n = options["sigmoid"], c.shape[1]

    def energy(v):
        quad, lin = 0.5 * (v * matvec(A, v)).sum(1), (inputs * v).sum(1)
        return quad - lin, 64 * torch.finfo(v.dtype).eps * (quad.abs() + lin.abs())

    def step(u, dt):
        v = g(u)
        aug = M.new_zeros(M.shape[0], n + 1, n + 1)
        aug[:, :n, :n] = M * (1 - (v / s) ** 2)[:, None, :]
        aug[:, :n, n] = matvec(M, v) + c
        return u + torch.linalg.matrix_exp(aug * dt)[:, :n, n]

    out, work, todo = (
        u.clone(),
        torch.zeros(u.shape[0], dtype=torch.int64, device=u.device),
        active.clone(),
    )
    for split in range(MAX_SPLITS + 1):
        pieces, trial, ok = 2**split, u, todo.clone()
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
