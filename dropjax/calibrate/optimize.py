"""Minimising the calibration loss: optax (L-BFGS, Adam, SGD) or Levenberg-Marquardt.

`fit` works in u = log(CD) and stops on convergence (`ftol` for `patience` iterations, or
`gtol`), at the iteration limit, or on divergence (a NaN/inf loss or one that grows by
`diverge_factor`), in which case the last finite iterate comes back with
`status = "diverged"`, never a NaN. Each optax iteration is one jitted step; a Gauss-Newton
iteration is one forward-mode Jacobian plus a few losses.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..least_squares import Damping, levenberg_marquardt
from .objective import Problem, Spec, loss, residuals_and_jacobian
from .observations import CalibrationError
from .targets import prior_terms


OPTIMIZERS = ("lbfgs", "adam", "sgd", "gauss_newton")
#: The table fit's damping schedule (the one it has always had: x4 / 3, mu >= 1e-9, a step
#: that does not raise the loss accepted; `max_linesearch_steps` tries per iteration).
DAMPING = Damping(mu0=1e-3, up=4.0, down=3.0, mu_min=1e-9, mu_max=math.inf, accept_equal=True)


@dataclasses.dataclass(frozen=True)
class OptimizerSettings:
    """How to minimise (see `fit`).

    - `name`: 'lbfgs' (optax L-BFGS with zoom line search), 'adam', 'sgd' (optax,
      momentum 0.9), or 'gauss_newton' (Levenberg-Marquardt on the weighted residuals,
      a forward-mode Jacobian per iteration: few iterations, best for the table).
    - `learning_rate`: step size in log(CD) for adam/sgd (ignored otherwise).
    - `max_iter`: iteration limit; `memory_size`: L-BFGS history.
    - `ftol`: stop when the relative decrease of the loss stays below it for
      `patience` iterations; `gtol`: stop when the gradient norm (in log CD) is below
      it, or for gauss_newton when the step is below `gtol` posterior standard deviations.
    - `diverge_factor`: stop as diverged when the loss exceeds the best loss times it.
    - `max_linesearch_steps`: L-BFGS zoom line search steps / Gauss-Newton damping tries.
    """

    name: str = "lbfgs"
    learning_rate: float = 0.01
    max_iter: int = 100
    memory_size: int = 10
    ftol: float = 1e-12
    gtol: float = 1e-3
    patience: int = 3
    diverge_factor: float = 1e3
    max_linesearch_steps: int = 30

    def validate(self):
        """`self`, or `CalibrationError` listing every bad setting with its value."""
        errs = []
        if self.name not in OPTIMIZERS:
            errs.append(f"optimizer.name = {self.name!r}: unknown; choose one of "
                        f"{list(OPTIMIZERS)}")
        for k in ("learning_rate", "diverge_factor"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                errs.append(f"optimizer.{k} = {v!r}: must be a positive number")
        for k in ("ftol", "gtol"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                errs.append(f"optimizer.{k} = {v!r}: must be a number >= 0")
        for k in ("max_iter", "memory_size", "patience", "max_linesearch_steps"):
            v = getattr(self, k)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                errs.append(f"optimizer.{k} = {v!r}: must be a whole number >= 1")
        if errs:
            raise CalibrationError("invalid optimizer settings:\n  " + "\n  ".join(errs))
        return self


@dataclasses.dataclass
class FitResult:
    """Outcome of `fit`.

    - `status`: 'converged', 'max_iter' or 'diverged'.
    - `phys`: fitted physical values (the last finite iterate when diverged), numpy.
    - `loss`: final loss at `phys`; `history`: loss per iteration (at the iterate
      before the step); `grad_norm`: per iteration (see `OptimizerSettings.gtol`).
    - `iterations`, `message`, `elapsed_s` (iterations), `compile_s`.
    """

    status: str
    phys: np.ndarray
    loss: float
    history: list
    grad_norm: list
    iterations: int
    message: str
    elapsed_s: float
    compile_s: float


def _make_optimizer(s: OptimizerSettings):
    import optax

    if s.name == "lbfgs":
        return optax.lbfgs(memory_size=s.memory_size, linesearch=optax.scale_by_zoom_linesearch(
            max_linesearch_steps=s.max_linesearch_steps))
    if s.name == "adam":
        return optax.adam(s.learning_rate)
    return optax.sgd(s.learning_rate, momentum=0.9)


class _Monitor:
    """Shared stopping rules: divergence, gtol, ftol with patience."""

    def __init__(self, settings: OptimizerSettings, log):
        self.s, self.log = settings, log
        self.history, self.gnorms = [], []
        self.best, self.best_x = math.inf, None
        self.small = 0
        self.status = "max_iter"
        self.message = f"stopped at optimizer.max_iter = {settings.max_iter}"

    def __call__(self, it, x, value, gn) -> bool:
        """Record iteration `it` at iterate `x`; True to stop."""
        s = self.s
        self.history.append(value)
        self.gnorms.append(gn)
        if self.log:
            cd = np.exp(np.asarray(x, float))
            self.log(f"iter {it:4d}  loss {value:.10g}  |grad| {gn:.3e}  " + (
                f"cd {float(cd):.6f}" if cd.ndim == 0 else f"cd[mid] {cd[cd.size // 2]:.6f}"))
        if not (math.isfinite(value) and math.isfinite(gn)):
            self.status, self.message = "diverged", f"loss became {value} at iteration {it}"
            return True
        if value > s.diverge_factor * self.best:
            self.status = "diverged"
            self.message = (f"loss grew to {value:.4g} at iteration {it}, more than "
                            f"optimizer.diverge_factor = {s.diverge_factor:g} x the best "
                            f"{self.best:.4g}")
            return True
        if value < self.best:
            self.best, self.best_x = value, x
        if gn < s.gtol:
            self.status = "converged"
            self.message = f"|grad| = {gn:.3g} < optimizer.gtol = {s.gtol:g}"
            return True
        if len(self.history) > 1:
            rel = (self.history[-2] - value) / max(abs(value), 1e-300)
            self.small = self.small + 1 if 0 <= rel < s.ftol else 0
            if self.small >= s.patience:
                self.status = "converged"
                self.message = (f"relative loss decrease < optimizer.ftol = {s.ftol:g} for "
                                f"{s.patience} iterations")
                return True
        return False


def fit(prob: Problem, spec: Spec, phys0, settings: OptimizerSettings = OptimizerSettings(),
        log: Callable[[str], None] | None = None) -> FitResult:
    """Minimise `loss` over the target's values, starting from `phys0`.

    Works in u = log(CD) (positive CD, relative steps). Each optax iteration is one
    jitted step (for L-BFGS including its line search: a few loss+gradient
    evaluations); Gauss-Newton iterations are one Jacobian plus a few losses.
    Stops when converged (`ftol` for `patience` iterations, or `gtol`), at `max_iter`,
    or when the loss is NaN/inf or exceeds `diverge_factor` x the best loss so far:
    then `status = 'diverged'` and `phys` is the last finite iterate, never a NaN.

    **Arguments:**
    - `prob`, `spec`: from `build_problem`; `phys0`: starting CD (scalar or table).
    - `settings`: `OptimizerSettings`; `log`: optional progress callback.

    **Returns:** `FitResult`.
    """
    settings.validate()
    dtype = jnp.result_type(prob.dt)
    u0 = jnp.log(jnp.asarray(phys0, dtype))
    if not bool(jnp.all(jnp.isfinite(u0))):
        raise CalibrationError(f"target.start: starting CD must be positive and finite, got "
                               f"{np.asarray(phys0).tolist()}")
    mon = _Monitor(settings, log)
    evaluate = jax.jit(lambda u, prob: loss(jnp.exp(u), prob, spec))
    run = _run_gauss_newton if settings.name == "gauss_newton" else _run_optax
    u, compile_s, elapsed = run(prob, spec, u0, settings, mon, evaluate)
    # the last iterate (not yet evaluated when the loop ran out) unless it is worse than
    # the best evaluated one or not finite: never hand back a NaN as a fit
    final_u, final = (mon.best_x if mon.best_x is not None else u0), mon.best
    if mon.status != "diverged" and u is not None:
        last = float(evaluate(u, prob))
        if math.isfinite(last) and last <= final:
            final_u, final = u, last
    if not math.isfinite(final):
        mon.status, mon.message = "diverged", mon.message + "; no finite iterate"
    return FitResult(status=mon.status, phys=np.exp(np.asarray(final_u, float)), loss=final,
                     history=mon.history, grad_norm=mon.gnorms, iterations=len(mon.history),
                     message=mon.message, elapsed_s=elapsed, compile_s=compile_s)


def _run_optax(prob, spec, u0, settings, mon, evaluate):
    import optax

    opt = _make_optimizer(settings)

    @jax.jit
    def step(u, state, prob):
        fu = lambda w: loss(jnp.exp(w), prob, spec)  # noqa: E731
        if settings.name == "lbfgs":
            value, grad = optax.value_and_grad_from_state(fu)(u, state=state)
            updates, state = opt.update(grad, state, u, value=value, grad=grad, value_fn=fu)
        else:
            value, grad = jax.value_and_grad(fu)(u)
            updates, state = opt.update(grad, state, u)
        return optax.apply_updates(u, updates), state, value, jnp.sqrt(jnp.sum(grad * grad))

    t0 = time.perf_counter()
    state = opt.init(u0)
    compiled = step.lower(u0, state, prob).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    u = u0
    for it in range(settings.max_iter):
        u_new, state_new, value, gn = compiled(u, state, prob)
        if mon(it, u, float(value), float(gn)):
            return (None if mon.status == "diverged" else u), compile_s, time.perf_counter() - t0
        if not bool(jnp.all(jnp.isfinite(u_new))):
            mon.status, mon.message = "diverged", f"the iterate became non-finite at iteration {it}"
            return None, compile_s, time.perf_counter() - t0
        u, state = u_new, state_new
    return u, compile_s, time.perf_counter() - t0


def _run_gauss_newton(prob, spec, u0, settings, mon, evaluate):
    """`least_squares.levenberg_marquardt` in u = log CD on r(exp(u)) and the prior (Marquardt
    scaling).

    Each iteration: r and J = dr/dc at c = exp(u) (one forward-mode Jacobian), the
    Gauss-Newton system (J_u^T J_u + P_u + mu diag) du = -g_u, a step accepted when
    the loss does not increase (mu /= 3) or retried with mu *= 4. The step norm in posterior
    standard deviations, sqrt(du^T H_u du), is the convergence measure (`gtol`)."""
    n_valid = float(prob.n_valid)
    t0 = time.perf_counter()
    residuals_and_jacobian.lower(jnp.exp(u0), prob, spec).compile()
    evaluate.lower(u0, prob).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    shape = np.shape(u0)
    dtype = jnp.result_type(prob.dt)
    to_j = lambda x: jnp.asarray(x.reshape(shape), dtype)  # noqa: E731

    def linearize(u):
        c = np.exp(u)
        r, jac = residuals_and_jacobian(to_j(c), prob, spec)
        r = np.asarray(r, float)
        jac = np.asarray(jac, float).reshape(r.size, -1)
        vp, gp, hp = prior_terms(spec.target, c)
        # chain rule to log space: dc/du = c
        return (0.5 * float(r @ r) + vp) / n_valid, (jac.T @ r + gp) * c, \
            (jac.T @ jac + hp) * np.outer(c, c)

    stopped_at = {}

    def stop(it, u, value, un, vn, du, h):
        stopped_at["u"] = u   # the monitor's stop keeps the iterate before the step
        return mon(it, u.reshape(shape), value, float(np.sqrt(max(du @ h @ du, 0.0))))

    damping = dataclasses.replace(DAMPING, max_tries=settings.max_linesearch_steps)
    res = levenberg_marquardt(linearize, lambda u: float(evaluate(to_j(u), prob)),
                              np.asarray(u0, float).reshape(-1), math.inf, damping=damping,
                              max_iter=settings.max_iter, stop=stop)
    elapsed = time.perf_counter() - t0
    it = res.iterations - 1
    if res.reason == "nonfinite":
        mon(it, res.x.reshape(shape), math.nan, math.nan)
        return None, compile_s, elapsed
    if res.reason == "no_decrease" and not mon(it, res.x.reshape(shape), res.value, 0.0):
        mon.status = "converged"
        mon.message = (f"no decreasing step after {settings.max_linesearch_steps} damping "
                       "increases (at the minimum to rounding)")
    u = stopped_at["u"] if res.reason == "stop" else res.x
    return (None if mon.status == "diverged" else u.reshape(shape)), compile_s, elapsed
