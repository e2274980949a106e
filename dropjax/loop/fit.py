"""Fitting a model to samples, and its prediction for held-out sondes.

Shared parameters (fitted on the fitting sondes, used unchanged on held-out ones) are fitted by
least squares with the project's one Levenberg-Marquardt (``dropjax.least_squares``: bounded
by clipping and an active set; here with a forward-difference Jacobian); the ones that enter linearly (the
layer w of ``vertical_air_motion``) are projected out first (variable projection), so it runs
over the few (at most ~4) nonlinear parameters. Local (per-sonde) parameters are linear given
the shared ones and are solved in closed form; the two alternate (backfitting, a few rounds).
The noise model is fitted to the residual at the end (``effects.noise.fit_noise``).

Why NumPy and not JAX here: the problems are small (at most ~40 shared parameters, ~10^4-10^5
samples), their structure changes at every candidate (about 30 different effect combinations
and fold shapes in one loop), and most of it is linear; a jitted JAX objective would be
retraced for every combination. SciPy's bounded ``least_squares`` was several times slower on
these tall problems (0.16 vs 0.04 s for the Reynolds fit on the 37k real samples).

Every effect-specific step is a method of the effect (``effects.base.Effect`` and its small
protocols): this module never tests an effect's name. The per-sonde (local) fit and the
held-out prediction live in :mod:`.local`.
"""
from __future__ import annotations

import numpy as np

from ..least_squares import Damping, clustered_covariance, fit_residual, forward_jacobian
from .effects import EFFECTS, Model, MultiStart, Projected, fit_noise, predict
from .features import FallSamples
from .local import fit_local, local_effects, predict_heldout

__all__ = ["fit_local", "fit_model", "fit_shared", "predict_heldout", "robust_scale",
           "shared_covariance"]

#: The loop's damping schedule (the one it has always had: x5 / 5, mu in [1e-12, 1e10],
#: diag(H) + 1e-12).
DAMPING = Damping(mu0=1e-3, up=5.0, down=5.0, mu_min=1e-12, mu_max=1e10, additive_floor=1e-12)


# --------------------------------------------------------------------------- shared fit
def _objective(model: Model, S: FallSamples):
    """``(nl, set_x, residual)``: the nonlinear shared parameters ``[(effect, names)]``, a
    setter of their vector, and the least-squares residual (model - measured, then the
    projectors' ridge rows) with the linear parameters projected out for the current values."""
    meas = S.meas
    projectors = {e.name: e.projector(model, S) if isinstance(e, Projected) else None
                  for e in model.effect_objects()}
    proj = [p for p in projectors.values() if p is not None]
    nl = [(n, names) for n, names in model.shared_layout() if projectors[n] is None]

    def set_x(x):
        i = 0
        for n, names in nl:
            model.shared[n] = np.array(x[i:i + len(names)], float)
            i += len(names)

    def residual():
        if not proj:
            return predict(model, S) - meas
        for p in proj:
            p.clear()
        c = predict(model, S) - meas
        rows = []
        for p in proj:
            c, extra = p.solve(c)
            rows += extra
        return np.concatenate([c, *rows])

    return nl, set_x, residual


def shared_covariance(model: Model, S: FallSamples, shared_only_resid=None):
    """Sonde-clustered (sandwich) covariance of the nonlinear shared parameters at the fit.

    **Arguments:**

    - `model`: a model fitted to `S` (it is left as it was).
    - `S`: the fitting samples.
    - `shared_only_resid`: optional residual (measured - model) of the model without its
      per-sonde terms; the clusters' scores use it, so a shared parameter's uncertainty
      includes the sondes' scatter about the shared law (what a new sonde sees).

    **Returns:** ``(names, cov)``: ``"effect.parameter"`` names and their covariance,
    (J'J)^-1 (sum_s J_s' r_s r_s' J_s) (J'J)^-1 x G / (G - 1) over the G sondes, J the
    forward-difference Jacobian of the projected residual (variable projection: the linear
    parameters' uncertainty is accounted for in the nonlinear ones').
    """
    m = model.copy()
    nl, set_x, residual = _objective(m, S)
    if not nl:
        return [], np.zeros((0, 0))
    x = np.concatenate([np.asarray(m.shared[n], float) for n, _ in nl])
    names = [f"{n}.{nm}" for n, nms in nl for nm in nms]
    r = residual()

    def fun(xx):
        set_x(xx)
        return residual()

    J = forward_jacobian(fun, x, r)
    set_x(x)
    r_data = r[:S.n] if shared_only_resid is None else -np.asarray(shared_only_resid, float)
    cov = clustered_covariance(J[:S.n], r_data, S.sonde_slices().values(), dof=1,
                               bread_jacobian=J)
    return names, cov


def fit_shared(model: Model, S: FallSamples, max_nfev: int = 100) -> Model:
    """Least-squares fit of the shared parameters (local ones held), in place.

    **Arguments:**

    - `model`: the model (its shared parameters are the starting point).
    - `S`: the samples to fit.
    - `max_nfev`: iterations of the Levenberg-Marquardt fit (per start).

    **Returns:** `model`, fitted. Effects with a projector (linear parameters) are solved for
    each value of the others; effects with extra starts (a fresh ``release_transient``: not
    convex in tau) are fitted from each and the best is kept.
    """
    nl, set_x, residual = _objective(model, S)
    if not nl:
        residual()
        return model
    x0 = np.concatenate([np.asarray(model.shared[n], float) for n, _ in nl])
    lo = np.concatenate([EFFECTS[n].bounds(model)[0] for n, _ in nl])
    hi = np.concatenate([EFFECTS[n].bounds(model)[1] for n, _ in nl])
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)

    def fun(x):
        set_x(x)
        return residual()

    starts = [x0]
    j = 0
    for n, names in nl:
        eff = EFFECTS[n]
        for alt in (eff.extra_starts(model, x0[j:j + len(names)])
                    if isinstance(eff, MultiStart) else []):
            x = x0.copy()
            x[j:j + len(names)] = alt
            starts.append(np.clip(x, lo + 1e-9, hi - 1e-9))
        j += len(names)
    best_x, best_cost = None, np.inf
    for xs in starts:
        x, cost, _ = fit_residual(fun, xs, lo, hi, damping=DAMPING, max_iter=max_nfev)
        if cost < best_cost:
            best_x, best_cost = x, cost
    set_x(best_x)
    residual()
    return model


def _fit_prepared(m: Model, S: FallSamples, rounds: int) -> None:
    """Backfit the local and the shared parameters of a prepared model to ``S``, in place."""
    if m.has_local:
        for _ in range(rounds):
            fit_local(m, S)
            fit_shared(m, S)
        fit_local(m, S)
    else:
        fit_shared(m, S)


def robust_scale(resid) -> float:
    """The residual's robust standard deviation, 1.4826 x its median absolute deviation."""
    r = np.asarray(resid, float)
    r = r[np.isfinite(r)]
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if r.size else 0.0


def fit_model(model: Model, S: FallSamples, rounds: int = 3, huber_iters: int = 8) -> Model:
    """Fit a model to ``S``.

    **Arguments:**

    - `model`: the model (a copy is fitted, warm-started from its parameters).
    - `S`: the samples.
    - `rounds`: alternations of the shared and the local fit when there are local parameters.
    - `huber_iters`: with ``settings.loss = 'huber'``, the iterations of Huber's
      modified-residual algorithm (Huber 1981, sec. 7.8): least squares on the
      pseudo-observations prediction + psi(residual), psi clipping at ``huber_k`` robust SDs
      (1.4826 MAD), whose fixed point is Huber's M-estimate. It needs no weights in the
      linear solves, so every effect's fit (projections, per-sonde solves) is used unchanged.

    **Returns:** the fitted copy. Effects prepare first (a pendulum without a frequency gets
    it from the residual spectrum of the model without it); the noise model is fitted to the
    residual at the end.
    """
    m = model.copy()
    for e in local_effects(m, in_order=True):
        e.prepare_fit(m, S, lambda mm: fit_model(mm, S, rounds=rounds, huber_iters=huber_iters))
    for e in local_effects(m):
        e.ensure_local(m, S)
    _fit_prepared(m, S, rounds)
    if m.settings.loss == "huber":
        x_prev = m.pack()
        for _ in range(huber_iters):
            pred = predict(m, S)
            r = S.meas - pred
            c = m.settings.huber_k * robust_scale(r)
            if not c > 0:
                break
            _fit_prepared(m, S.with_meas(pred + np.clip(r, -c, c)), rounds)
            x = m.pack()
            if x.size == 0 or np.max(np.abs(x - x_prev)) < 1e-6:
                break
            x_prev = x
    resid = S.meas - predict(m, S)
    m.noise = fit_noise(resid, S, m.noise.get("kind", "ar1"), init=m.noise)
    return m
