"""A Laplace approximation of the loop's hierarchical model: the posterior without sampling.

The loop's sonde-clustered sandwich covariance (``fit.shared_covariance``) is right for a
drag law alone, but it leaves out what the w prior does beside a drag scale: the prior shrinks
the layer w towards 0 and the data then trade w against the scale, so the scale's uncertainty
is larger than the sandwich says (0.34 of the NUTS posterior SD on the Reynolds law + w
scenario, ``docs/loop.md`` 7.5c). NUTS (``posterior.sample_posterior``) gets it right but needs
NumPyro and minutes. This module gets the same Gaussian answer in well under a second, from the
same model (``posterior.posterior_data``: the sondes' layer means,
``y_sl = q_s mean_l(V(theta, beta)) - w_l + e_sl``):

* the hyperparameters at their estimates (an empirical-Bayes plug-in): ``tau``, the SD of
  log q_s, from the loop's per-sonde factors; ``sigma``, one sonde's layer-mean scatter, from
  the cells' residual at the mode (degrees of freedom counted);
* the mode of theta, beta, log q_s and w under their priors (N(0, 1) on the drag log-scales
  and beta, N(0, tau^2) on log q_s, the loop's own w prior with its column-mean term) by
  Gauss-Newton steps from the loop's fit;
* the covariance the inverse of the Gauss-Newton Hessian at the mode, J'J / sigma^2 + the
  prior precision (J: the cells' Jacobian, analytic in log q_s and w, central differences in
  the few drag parameters; J'J assembled by blocks, so memory grows with sondes x layers,
  not cells x sondes).

:func:`laplace_draws` returns Gaussian draws in the layout of NUTS's, so the comparison and
the widening of ``drag_law.yaml``'s SEs (``posterior.compare``, ``posterior.widen_law``) are
the same code for both. Checked against NUTS in ``tests/test_loop_posterior.py`` and
``scripts/loop_posterior.py`` (docs/loop.md 7.5d). NumPy only (no JAX flags touched).
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from .posterior import PosteriorData, cell_means

__all__ = ["TAU_MIN", "laplace", "laplace_draws", "laplace_summary"]

TAU_MIN = 0.005   # the smallest SD of log q_s the plug-in uses (a prior precision, not 1/0)
_FD_STEP = 1e-5   # central-difference step of the drag parameters (log-scales, beta)


def _split(d: PosteriorData, x):
    """``(theta, beta, log_q, w)`` of the parameter vector ``x``."""
    p, nb = len(d.names), int(d.beta_fit is not None)
    n_q = d.sonde_ids.size if d.has_q else 0
    theta, beta = x[:p], (x[p] if nb else 0.0)
    log_q = x[p + nb:p + nb + n_q] if d.has_q else np.zeros(d.sonde_ids.size)
    w = x[p + nb + n_q:] if d.has_w else np.zeros(d.n_layers)
    return theta, beta, log_q, w


def _mu(d, x):
    return cell_means(d, *_split(d, x), xp=np)


def _normal_equations(d: PosteriorData, x):
    """``(J'J, J'r)`` of the cells at ``x`` (r = y - mu), assembled by blocks without the
    dense Jacobian (a campaign has 10^4-10^5 cells and 10^3 sondes): central differences in
    the drag parameters; analytic in log q_s (the cell's fall-speed part, in its sonde's
    column) and w (-1 in its layer's column)."""
    n_drag = len(d.names) + int(d.beta_fit is not None)
    mu = _mu(d, x)
    r = np.asarray(d.y_cell, float) - mu
    cols = []
    for j in range(n_drag):
        e = np.zeros_like(x)
        e[j] = _FD_STEP
        cols.append((_mu(d, x + e) - _mu(d, x - e)) / (2.0 * _FD_STEP))
    Jd = np.column_stack(cols) if cols else np.zeros((mu.size, 0))
    _, _, _, w = _split(d, x)
    a = mu + w[d.cell_layer]          # d mu / d log q_s of the cell's sonde
    n_s, n_l = d.sonde_ids.size, d.n_layers
    son, lay = d.cell_sonde, d.cell_layer
    blocks = [[Jd.T @ Jd]]
    rhs = [Jd.T @ r]

    def by(idx, v, n):
        return np.bincount(idx, v, minlength=n)

    if d.has_q:
        dq = np.array([by(son, Jd[:, j] * a, n_s) for j in range(n_drag)]).reshape(n_drag, n_s)
        blocks[0].append(dq)
        blocks.append([dq.T, np.diag(by(son, a * a, n_s))])
        rhs.append(by(son, a * r, n_s))
    if d.has_w:
        dw = -np.array([by(lay, Jd[:, j], n_l) for j in range(n_drag)]).reshape(n_drag, n_l)
        blocks[0].append(dw)
        if d.has_q:
            qw = -by(son * n_l + lay, a, n_s * n_l).reshape(n_s, n_l)
            blocks[1].append(qw)
            blocks.append([dw.T, qw.T, np.diag(by(lay, np.ones(mu.size), n_l))])
        else:
            blocks.append([dw.T, np.diag(by(lay, np.ones(mu.size), n_l))])
        rhs.append(-by(lay, r, n_l))
    return np.block(blocks), np.concatenate(rhs), r


def _prior_precision(d: PosteriorData, tau: float) -> np.ndarray:
    """The prior precision of ``x`` (all prior means 0): 1 on the drag parameters, 1/tau^2 on
    log q_s, the w prior's K^-1 plus its column-mean term u u' / sd^2."""
    n_drag = len(d.names) + int(d.beta_fit is not None)
    blocks = [np.eye(n_drag)]
    if d.has_q:
        blocks.append(np.eye(d.sonde_ids.size) / max(tau, TAU_MIN) ** 2)
    if d.has_w:
        k_inv = sla.cho_solve((d.w_chol, True), np.eye(d.n_layers))
        u = np.asarray(d.w_col_u, float)
        blocks.append(k_inv + np.outer(u, u) / d.w_col_sd ** 2)
    return sla.block_diag(*blocks)


def _start(d: PosteriorData) -> np.ndarray:
    parts = [np.asarray(d.theta_fit, float)]
    if d.beta_fit is not None:
        parts.append([d.beta_fit])
    if d.has_q:
        parts.append(np.log(np.maximum(np.asarray(d.q_fit, float), 1e-6)))
    if d.has_w:
        parts.append(np.asarray(d.w_fit if d.w_fit is not None else np.zeros(d.n_layers)))
    return np.concatenate([np.asarray(p, float) for p in parts])


def laplace(d: PosteriorData, tau: float | None = None, iters: int = 20) -> dict:
    """The Laplace approximation of the hierarchical model of ``d``.

    **Arguments:** ``d`` (``posterior.posterior_data``); ``tau``: the SD of log q_s (default:
    the SD of the loop's fitted log q_s); ``iters``: at most this many Gauss-Newton steps.

    **Returns:** ``{"x", "cov", "tau", "sigma", "iterations", "converged"}``: the mode, its
    covariance (the parameter order of ``_split``: theta, beta, log q_s, w) and the plug-in
    hyperparameters.
    """
    if tau is None:
        lq = np.log(np.maximum(np.asarray(d.q_fit, float), 1e-6))
        tau = float(np.std(lq, ddof=1)) if d.has_q and lq.size > 1 else TAU_MIN
    tau = max(float(tau), TAU_MIN)
    P0 = _prior_precision(d, tau)
    y = np.asarray(d.y_cell, float)
    x = _start(d)
    n_drag = len(d.names) + int(d.beta_fit is not None)
    dof = max(y.size - n_drag - (d.n_layers if d.has_w else 0), 1)
    sigma = float(np.sqrt(np.sum((y - _mu(d, x)) ** 2) / dof))
    converged = False
    it = 0
    for it in range(1, iters + 1):
        JtJ, Jtr, _ = _normal_equations(d, x)
        step = sla.solve(JtJ / sigma ** 2 + P0, Jtr / sigma ** 2 - P0 @ x, assume_a="pos")
        x = x + step
        sigma = float(np.sqrt(np.sum((y - _mu(d, x)) ** 2) / dof))
        if np.max(np.abs(step)) < 1e-9:
            converged = True
            break
    JtJ, _, _ = _normal_equations(d, x)
    cov = sla.cho_solve(sla.cho_factor(JtJ / sigma ** 2 + P0), np.eye(x.size))
    return {"x": x, "cov": cov, "tau": tau, "sigma": sigma, "iterations": it,
            "converged": converged}


def laplace_draws(d: PosteriorData, n: int = 4000, seed: int = 0, fit: dict | None = None
                  ) -> dict:
    """Draws of the Laplace approximation in the layout of ``posterior.sample_posterior``'s
    (``theta``, ``beta``, ``log_q``, ``w``, ``tau`` and ``sigma`` held at their plug-in values,
    ``diagnostics``), so that ``posterior.compare`` and ``posterior.widen_law`` take either.
    ``fit``: a :func:`laplace` result (computed when not given)."""
    fit = fit or laplace(d)
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(fit["cov"] + 1e-15 * np.eye(fit["x"].size))
    xs = fit["x"] + rng.standard_normal((n, fit["x"].size)) @ L.T
    p, nb = len(d.names), int(d.beta_fit is not None)
    n_q = d.sonde_ids.size if d.has_q else 0
    out = {"theta": xs[:, :p], "sigma": np.full(n, fit["sigma"])}
    if nb:
        out["beta"] = xs[:, p]
    if d.has_q:
        out["log_q"] = xs[:, p + nb:p + nb + n_q]
        out["tau"] = np.full(n, fit["tau"])
    if d.has_w:
        out["w"] = xs[:, p + nb + n_q:]
    out["diagnostics"] = {"method": "laplace", "iterations": fit["iterations"],
                          "converged": fit["converged"], "num_samples": n}
    return out


def laplace_summary(model, S) -> dict | None:
    """The Laplace posterior of a final model that has w layers beside a drag scale (the case
    the sandwich gets too small; None otherwise), JSON-ready: per sonde type the cd_scale and
    beta means and SDs (``types``, what ``posterior.widen_law`` takes), the w layers' SDs
    (``w_sd_ms``, per layer of the grid), the plug-in hyperparameters and the iterations."""
    from .effects import VerticalAirMotion
    from .posterior import LINEAR_DRAG, posterior_data, type_summary

    if not (model.has(VerticalAirMotion.name) and any(model.has(n) for n in LINEAR_DRAG)):
        return None
    d = posterior_data(model, S)
    fit = laplace(d)
    draws = laplace_draws(d, fit=fit)
    sd = np.sqrt(np.maximum(np.diag(fit["cov"]), 0.0))
    return {"method": ("Laplace approximation of the hierarchical model (loop/laplace.py): "
                       "plug-in tau and sigma, Gauss-Newton mode, inverse Hessian"),
            "types": type_summary(d, draws), "w_sd_ms": sd[-d.n_layers:].tolist(),
            "w_mean_ms": fit["x"][-d.n_layers:].tolist(), "tau": fit["tau"],
            "sigma_ms": fit["sigma"], "iterations": fit["iterations"],
            "converged": fit["converged"], "n_cells": int(d.n_cell.size)}
