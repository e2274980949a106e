"""What the data determine: Fisher information, posterior, resolution, visited angles.

`information` takes the forward-mode Jacobian of the weighted residuals; the posterior
covariance is H^-1 (H = F + prior) and the model-resolution matrix R = H^-1 F says how much
of each knot the data, not the prior, determine. `table_diagnostics` compares a fitted CD
table with the truth where the sondes flew, and `explain` says it in words.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import aero as aero_mod
from .ensemble import simulate
from .objective import Problem, Spec, residuals_and_jacobian
from .targets import prior_terms


def information(phys, prob: Problem, spec: Spec) -> dict:
    """Fisher information of the target's values from the observations (forward-mode
    Jacobian of the weighted residuals), the prior's Hessian, the posterior covariance
    H^-1 (H = F + prior) and the model-resolution matrix R = H^-1 F.

    diag(R)[k] in [0, 1] is the share of knot k that the data determine (1: data
    alone; 0: prior alone). Units: the NLL (not divided by n_valid).

    **Returns:** dict of numpy arrays `fisher`, `prior`, `covariance`, `resolution`
    (diagonal), `std` (posterior std per value), `fisher_diag`.
    """
    phys = jnp.asarray(phys, jnp.result_type(prob.dt))
    r, jac = residuals_and_jacobian(phys, prob, spec)
    jac = np.asarray(jac, float).reshape(r.shape[0], -1)
    fisher = jac.T @ jac
    _, _, prior = prior_terms(spec.target, np.asarray(phys, float).reshape(-1))
    h = fisher + prior
    cov = np.linalg.pinv(h)
    res = cov @ fisher
    return dict(fisher=fisher, prior=prior, covariance=cov, resolution=np.diag(res).copy(),
                std=np.sqrt(np.clip(np.diag(cov), 0, None)), fisher_diag=np.diag(fisher).copy())


def spline_basis(table: aero_mod.AeroTable, alpha, interp: str = "cubic") -> np.ndarray:
    """Weights w (n_alpha, n_knots) with CD(alpha) = w @ cd_knots (the interpolation
    is linear in the table values)."""
    alpha = jnp.atleast_1d(jnp.asarray(alpha, table.alpha.dtype))

    def cd_at(cd):
        t = dataclasses.replace(table, cd=cd)
        itp = aero_mod.prepare(t, interp)
        return jax.vmap(lambda a: aero_mod.coefficients(itp, a)[0])(alpha)

    return np.asarray(jax.jacfwd(cd_at)(table.cd), float)


def visited_alpha(traj, valid=None) -> np.ndarray:
    """Angles of attack (rad) of all saved samples before landing (and `valid`)."""
    m = ~np.asarray(traj.landed)
    if valid is not None:
        m &= np.asarray(valid)
    return np.asarray(traj.alpha, float)[m]


def table_diagnostics(table_true, fitted, start, alpha_visits, info: dict, interp="cubic",
                      resolution_threshold: float = 0.5) -> dict:
    """Compare a fitted CD table with the truth where the sondes flew.

    **Arguments:**
    - `table_true`: `AeroTable` with the true CD (None when unknown); `fitted`,
      `start`: knot values (n,).
    - `alpha_visits`: visited angles of attack (rad), e.g. `visited_alpha`.
    - `info`: from `information`; `resolution_threshold`: a knot is *constrained*
      when diag(R) >= it (the data, not the prior, determine most of it).

    **Returns:** dict (JSON-able): knots in degrees, the visit histogram per knot
    (bins of one knot spacing centred on the knots), resolution, posterior std,
    constrained knot list and, with a truth, the errors: `rms_visited` (RMS of
    CD_fit(alpha) - CD_true(alpha) over the visited samples), `rms_constrained_knots`,
    `rms_all_knots`, `max_abs_visited`.
    """
    tab = table_true
    knots = np.degrees(np.asarray(tab.alpha if tab is not None else info["knots"], float))
    edges = np.concatenate([[knots[0] - 0.5 * (knots[1] - knots[0])],
                            0.5 * (knots[1:] + knots[:-1]),
                            [knots[-1] + 0.5 * (knots[-1] - knots[-2])]])
    a_deg = np.degrees(np.asarray(alpha_visits, float))
    hist, _ = np.histogram(np.clip(a_deg, edges[0], edges[-1] - 1e-9), bins=edges)
    res = np.asarray(info["resolution"], float)
    constrained = res >= resolution_threshold
    knots = np.round(knots, 6)
    out = dict(knots_deg=knots.tolist(), visits=hist.astype(int).tolist(),
               visit_fraction=(hist / max(hist.sum(), 1)).round(6).tolist(),
               alpha_visited_deg=dict(min=float(a_deg.min()), p01=float(np.percentile(a_deg, 1)),
                                      p50=float(np.median(a_deg)),
                                      p99=float(np.percentile(a_deg, 99)),
                                      max=float(a_deg.max()), n=int(a_deg.size)),
               resolution=res.round(6).tolist(), posterior_std=np.asarray(info["std"]).tolist(),
               resolution_threshold=resolution_threshold,
               constrained_knots_deg=knots[constrained].tolist(),
               unconstrained_knots_deg=knots[~constrained].tolist())
    if tab is not None:
        true = np.asarray(tab.cd, float)
        fitted = np.asarray(fitted, float)
        w = spline_basis(tab, np.asarray(alpha_visits), interp)
        err_v = w @ (fitted - true)
        out.update(rms_visited=float(np.sqrt(np.mean(err_v**2))),
                   max_abs_visited=float(np.max(np.abs(err_v))),
                   rms_constrained_knots=float(np.sqrt(np.mean((fitted - true)[constrained] ** 2)))
                   if constrained.any() else None,
                   rms_all_knots=float(np.sqrt(np.mean((fitted - true) ** 2))),
                   start_rms_visited=float(np.sqrt(np.mean((w @ (np.asarray(start) - true)) ** 2))))
    return out


def explain(diag: dict) -> str:
    """The `table_diagnostics` of a fit in words: which knots the data constrain, which
    have no sample nearby, which are visited only briefly."""
    knots = np.asarray(diag["knots_deg"])
    con = np.asarray(diag["constrained_knots_deg"])
    vis = np.asarray(diag["visits"])
    a = diag["alpha_visited_deg"]
    if con.size == 0:
        return "no knot is constrained by the data: the fit is the smoothness prior's"
    no_data = knots[vis == 0]
    few = [k for k in diag["unconstrained_knots_deg"] if k not in set(no_data.tolist())]
    txt = (f"The sondes visit alpha from {a['min']:.1f} to {a['max']:.1f} deg (1-99 % range "
           f"{a['p01']:.1f} to {a['p99']:.1f}, median {a['p50']:.1f}). Knots {con.min():.0f} to "
           f"{con.max():.0f} deg are constrained: the data give at least "
           f"{diag['resolution_threshold']:.0%} of each (diag of the resolution matrix "
           "R = H^-1 F). ")
    if no_data.size:
        txt += (f"{no_data.size} knots ({', '.join(f'{k:.0f}' for k in no_data)} deg) have no "
                "sample within half a knot spacing: CD there changes nothing the sondes measure, "
                "so it is set by the priors alone (the smoothness prior continues the "
                "constrained part; the weak ridge pulls it toward target.ridge_center). ")
    if few:
        txt += (f"Knots {', '.join(f'{k:.0f}' for k in few)} deg are visited only briefly (the "
                "decaying tilt at release, gusts) or sit where the spline's basis overlaps "
                "better-observed neighbours: the data determine less than half of them.")
    return txt


def table_report(sim, target, prob: Problem, spec: Spec, fitted, start, info: dict, truth=None,
                 traj=None, valid=None, resolution_threshold: float = 0.5) -> dict:
    """`table_diagnostics` of a fitted CD table, with its `explanation`.

    **Arguments:**
    - `sim`: the `simconfig.Simulation`; `target`, `prob`, `spec`: the fit's.
    - `fitted`, `start`: knot values (n,); `info`: from `information` at `fitted`.
    - `truth`: the true `SondeParams` (None when unknown); `traj`: the true trajectory
      (None: the angles the fitted model visits are simulated); `valid`: observed samples.

    **Returns:** `(diag, table)`: the diagnostics dict and the `AeroTable` they refer to (the
    true one, or the fitted one without a truth).
    """
    if traj is None:
        traj = simulate(sim.model, target.apply(sim.params, jnp.asarray(fitted)), sim.wind,
                        prob.release_times, sim.release, sim.dt, sim.n_inner, spec.n_save,
                        sim.interp)
    visits = visited_alpha(traj, valid)
    tab = truth.aero if truth is not None else dataclasses.replace(
        sim.params.aero, cd=jnp.asarray(fitted))
    diag = table_diagnostics(tab if truth is not None else None, fitted, start, visits,
                             dict(info, knots=np.asarray(sim.params.aero.alpha)), sim.interp,
                             resolution_threshold)
    diag["explanation"] = explain(diag)
    return diag, tab
