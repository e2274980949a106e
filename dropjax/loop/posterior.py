"""The loop's final model sampled: a hierarchical Bayesian fit of the same batch (issue 22).

The loop states its answer as point values with sonde-clustered (sandwich) standard errors
(``fit.shared_covariance``). This module checks them against sampling: the final model's drag
law, per-sonde factors and w layers written as one hierarchical model in JAX and sampled with
NumPyro's NUTS (``numpyro``, an optional dependency: ``pip install dropjax[posterior]``).

The data are the sondes' layer means (one value per sonde and ``layer_m`` layer, the cells
the loop's w prior counts as independent): ``y_sl = q_s mean_l(V(theta)) - w_l + e_sl``,

* V(theta): the loop's own drag fall speed (``fall.fall_speed_from_log_k``) with the log-scales
  of the model's drag effects (``drag_scale``, ``drag_vs_reynolds``' scale, ``drag_scale_by_type``,
  ``drag_scale_by_group``) as a linear design on log K, read from the effects themselves, and
  beta when the model has ``drag_vs_reynolds``; flat-ish priors N(0, 1) on all of them;
* q_s: ``sonde_drag_scatter``'s factor, log q_s ~ N(0, tau^2), tau ~ HalfNormal(0.1);
* w_l: ``vertical_air_motion``'s layers with the loop's own prior (``w_prior_covariance`` and
  the column-mean term);
* e_sl ~ N(0, sigma^2), sigma ~ HalfNormal(1): one sonde's layer-mean scatter.

Other effects of the final model (transient, pendulum, noise terms, the density choice, the
effective gravity) are held at the loop's fit and said so in the result (``held``).
"""
from __future__ import annotations

import numpy as np

from .effects import EFFECTS, Model, layer_index, predict_parts, sonde_factors
from .effects.motion import w_prior_covariance
from .features import FallSamples

__all__ = ["PosteriorData", "compare", "posterior_data", "sample_posterior", "type_draws",
           "type_summary", "widen_law"]

MIN_CELL_SAMPLES = 10          # samples of a sonde in a layer for its layer mean
MAX_EVAL = 6                   # samples of a cell at which the change of its mean fall speed
                               # away from the fit is evaluated (exact at the fit)
LINEAR_DRAG = ("drag_scale", "drag_vs_reynolds", "drag_scale_by_type", "drag_scale_by_group")
SAMPLED = LINEAR_DRAG + ("sonde_drag_scatter", "vertical_air_motion")


class PosteriorData:
    """The arrays the JAX model needs (NumPy; built by :func:`posterior_data`)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


def _total_log_k(model: Model, S: FallSamples) -> np.ndarray:
    """log K of the drag law per sample: the file's m / (CD A), the effects' log-scales and
    ``drag_vs_reynolds``' own scale (what ``fall_speed_from_log_k`` adds)."""
    from .. import fall

    lk = np.log(fall.mass_ratio(S.mass, S.cd, S.area))
    scale = 0.0
    for e in model.effect_objects():
        lk = e.log_k(model, S, lk)
        scale = e.drag_law(model, S).get("log_scale", scale)
    return lk + scale


def _design(model: Model, S: FallSamples):
    """``(names, X, log_k0)``: the linear log-scale parameters of the drag effects and their
    design on log K (log K = log_k0 + X theta), read by unit steps from the effects."""
    m = model.copy()
    slots = []
    for n in LINEAR_DRAG:
        if not m.has(n):
            continue
        for i, nm in enumerate(EFFECTS[n].shared_names(m)):
            if n == "drag_vs_reynolds" and nm == "beta":
                continue
            slots.append((n, i, f"{n}.{nm}"))
    theta = np.array([m.shared[n][i] for n, i, _ in slots], float)
    for n, i, _ in slots:
        m.shared[n][i] = 0.0
    lk0 = _total_log_k(m, S)
    X = np.zeros((S.n, len(slots)))
    for j, (n, i, _) in enumerate(slots):
        m.shared[n][i] = 1.0
        X[:, j] = _total_log_k(m, S) - lk0
        m.shared[n][i] = 0.0
    fitted = _total_log_k(model, S)
    if slots and not np.allclose(lk0 + X @ theta, fitted, rtol=0, atol=1e-9):
        raise ValueError("the drag effects' log-scales are not linear in log K: "
                         "this model cannot be sampled by dropjax.loop.posterior")
    return [s[2] for s in slots], X, lk0, theta


def posterior_data(model: Model, S: FallSamples, max_eval: int = MAX_EVAL) -> PosteriorData:
    """The sonde-layer cells of ``S`` and the model's fixed parts, for :func:`sample_posterior`.

    ``model`` is the loop's final model fitted to ``S`` (``run.LoopResult.model``);
    ``max_eval``: the samples of a cell at which its mean fall speed is evaluated."""
    st = model.settings
    held = [n for n in model.effects if n not in SAMPLED]
    names, X, lk0, theta = _design(model, S)
    _, add, local = predict_parts(model, S)
    # the fixed parts: what the held effects add (w is sampled, so its term is put back)
    w_fit = model.shared.get("vertical_air_motion")
    li = layer_index(S.z, st)
    fixed_add = add + local + (w_fit[li] if w_fit is not None else 0.0)
    y = S.meas - fixed_add
    cell = np.asarray(S.sonde, np.int64) * st.n_layers() + li
    ok = np.isfinite(y)
    ids, inv, cnt = np.unique(cell[ok], return_inverse=True, return_counts=True)
    keep_cell = cnt >= MIN_CELL_SAMPLES
    sel = np.flatnonzero(ok)[keep_cell[inv]]
    ids, inv = np.unique(cell[sel], return_inverse=True)
    sondes = ids // st.n_layers()
    uniq_sondes, sonde_of_cell = np.unique(sondes, return_inverse=True)
    law = {}
    for e in model.effect_objects():
        law.update(e.drag_law(model, S))
    beta = float(law["beta"]) if "beta" in law else None
    geff = np.full(S.n, st.g)
    for e in model.effect_objects():
        geff = e.gravity(model, S, geff)
    rho = S.rho(model.density)
    log_x = (np.log(rho * np.sqrt(4.0 * S.area / np.pi) / (S.mu * st.re_ref))
             if beta is not None else np.zeros(S.n))
    K = w_prior_covariance(st)
    K[np.diag_indices_from(K)] += 1e-6 * st.w_prior_sd_ms ** 2 + 1e-12
    n_cell = np.bincount(inv, minlength=ids.size).astype(float)
    layer_cnt = np.bincount(li[sel], minlength=st.n_layers()).astype(float)
    types = {i.index: i.type_label for i in S.sondes}
    # the cell's mean fall speed from at most MAX_EVAL samples of it, evenly spaced (V varies
    # smoothly over a layer; the data mean y uses every sample)
    order = np.argsort(inv, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size) - np.repeat(np.cumsum(n_cell) - n_cell,
                                                    n_cell.astype(int)).astype(int)
    frac = (np.minimum(n_cell, max_eval) / n_cell)[inv]      # k_c / n_c per sample
    pos = (rank + 0.5) * frac + 0.5                              # crosses j + 1 at bin centres
    pick = np.floor(pos) - np.floor(pos - frac) >= 1
    ev, ev_cell = sel[pick], inv[pick]
    lv0 = np.log(2.0 * geff / rho) + lk0 + X @ theta
    b_fit = beta if beta is not None else 0.0
    v_fit = np.exp((lv0 - b_fit * log_x) / (2.0 + b_fit))     # the law's V at the fit
    return PosteriorData(
        names=names, theta_fit=theta, beta_fit=beta, held=held,
        X=X[ev], lk0=lk0[ev], log_2g_rho=np.log(2.0 * geff[ev] / rho[ev]),
        log_x=log_x[ev], cell=ev_cell, n_cell=n_cell,
        v_fit_cell=np.bincount(inv, v_fit[sel], minlength=ids.size) / n_cell,
        v_fit_eval=np.bincount(ev_cell, v_fit[ev], minlength=ids.size),
        y_cell=np.bincount(inv, y[sel]) / n_cell,
        cell_layer=ids % st.n_layers(), cell_sonde=sonde_of_cell, sonde_ids=uniq_sondes,
        sonde_types=[types.get(int(s), "") for s in uniq_sondes],
        has_q=model.has("sonde_drag_scatter"), has_w=model.has("vertical_air_motion"),
        q_fit=(q[uniq_sondes] if (q := sonde_factors(model)) is not None
               else np.ones(uniq_sondes.size)),
        w_fit=(np.asarray(w_fit, float) if w_fit is not None else None),
        w_chol=np.linalg.cholesky(K), w_col_u=layer_cnt / max(layer_cnt.sum(), 1.0),
        w_col_sd=st.w_prior_column_mean_sd_ms, n_layers=st.n_layers(),
        z_layers=0.5 * (st.layer_edges()[:-1] + st.layer_edges()[1:]))


def cell_means(d: PosteriorData, theta, beta, log_q, w, xp=None):
    """The model's layer-mean fall speed of every cell: the mean over the cell's samples of
    q_s V(theta, beta) minus its layer's w. ``xp``: ``numpy`` (the Laplace approximation) or
    None for JAX (NUTS)."""
    if xp is np:
        def segment_sum(v, seg, n):
            return np.bincount(seg, v, minlength=n)
    else:
        import jax
        import jax.numpy as xp

        def segment_sum(v, seg, n):
            return jax.ops.segment_sum(v, seg, num_segments=n)

    lk = xp.asarray(d.lk0) + xp.asarray(d.X) @ theta
    lv0 = xp.asarray(d.log_2g_rho) + lk
    logv = (lv0 - beta * xp.asarray(d.log_x)) / (2.0 + beta)
    v = segment_sum(xp.exp(logv), xp.asarray(d.cell), d.n_cell.size)
    # the cell's exact mean at the fit, times the change the evaluated samples see
    v = xp.asarray(d.v_fit_cell) * v / xp.asarray(d.v_fit_eval)
    v = v * xp.exp(log_q)[xp.asarray(d.cell_sonde)]
    return v - w[xp.asarray(d.cell_layer)]


def _numpyro_model(d: PosteriorData):
    import jax.numpy as jnp
    import numpyro
    import numpyro.distributions as dist

    def model():
        p = len(d.names)
        theta = (numpyro.sample("theta", dist.Normal(0.0, 1.0).expand([p]).to_event(1))
                 if p else jnp.zeros(0))
        beta = (numpyro.sample("beta", dist.Normal(0.0, 1.0)) if d.beta_fit is not None
                else 0.0)
        n_s = d.sonde_ids.size
        if d.has_q:
            tau = numpyro.sample("tau", dist.HalfNormal(0.1))
            eta = numpyro.sample("eta", dist.Normal(0.0, 1.0).expand([n_s]).to_event(1))
            log_q = numpyro.deterministic("log_q", tau * eta)
        else:
            log_q = jnp.zeros(n_s)
        if d.has_w:
            zeta = numpyro.sample("zeta", dist.Normal(0.0, 1.0).expand([d.n_layers])
                                  .to_event(1))
            w = numpyro.deterministic("w", jnp.asarray(d.w_chol) @ zeta)
            col = jnp.asarray(d.w_col_u) @ w
            numpyro.factor("w_column_mean", -0.5 * (col / d.w_col_sd) ** 2)
        else:
            w = jnp.zeros(d.n_layers)
        sigma = numpyro.sample("sigma", dist.HalfNormal(1.0))
        mu = cell_means(d, theta, beta, log_q, w)
        numpyro.sample("y", dist.Normal(mu, sigma), obs=jnp.asarray(d.y_cell))

    return model


def sample_posterior(d: PosteriorData, *, num_warmup: int = 500, num_samples: int = 1000,
                     num_chains: int = 2, seed: int = 0) -> dict:
    """NUTS draws of the hierarchical model (``{site: array (chains * draws, ...)}``) and the
    sampler's diagnostics (``diagnostics``: the largest split R-hat and the smallest effective
    sample size over the parameters). Needs ``numpyro``."""
    import jax
    from numpyro.diagnostics import summary
    from numpyro.infer import MCMC, NUTS, init_to_value

    init = {"sigma": 0.2}
    if d.names:
        init["theta"] = np.asarray(d.theta_fit, float)
    if d.beta_fit is not None:
        init["beta"] = d.beta_fit
    mcmc = MCMC(NUTS(_numpyro_model(d), init_strategy=init_to_value(values=init)),
                num_warmup=num_warmup, num_samples=num_samples, num_chains=num_chains,
                chain_method="sequential", progress_bar=False)
    mcmc.run(jax.random.PRNGKey(seed))
    by_chain = mcmc.get_samples(group_by_chain=True)
    diag = summary({k: v for k, v in by_chain.items() if k in ("theta", "beta", "tau",
                                                               "sigma", "w")})
    rhat = max(float(np.nanmax(v["r_hat"])) for v in diag.values())
    ess = min(float(np.nanmin(v["n_eff"])) for v in diag.values())
    out = {k: np.asarray(v) for k, v in mcmc.get_samples().items()}
    out["diagnostics"] = {"max_r_hat": rhat, "min_ess": ess, "num_chains": num_chains,
                          "num_samples": num_samples,
                          "divergences": int(np.sum(mcmc.get_extra_fields()["diverging"]))}
    return out


def _type_rows(d: PosteriorData):
    """Per sonde type: the mean design row of its sondes' cells (the law of the type's average
    sonde: its drag_scale_by_group offsets weighted as its sondes are)."""
    rows = {}
    for t in sorted(set(d.sonde_types)):
        cells = np.isin(d.cell_sonde, [k for k, tt in enumerate(d.sonde_types) if tt == t])
        idx = np.isin(d.cell, np.flatnonzero(cells))
        rows[t] = d.X[idx].mean(axis=0) if d.X.shape[1] else np.zeros(0)
    return rows


def compare(d: PosteriorData, draws: dict, law_cov, w_profile: dict | None = None,
            q_sd: float | None = None) -> dict:
    """The loop's values and standard errors beside the posterior's means and SDs.

    **Arguments:** ``d`` and ``draws`` (:func:`sample_posterior`); ``law_cov``: the loop's
    ``(names, cov)`` (``fit.shared_covariance``); ``w_profile``: the report's ``w_profile``;
    ``q_sd``: the loop's SD of log q_s.

    **Returns:** ``{"parameters": [...], "w": [...], "diagnostics", "held"}``; each row has the
    loop's value and SE, the posterior mean and SD, ``z`` = (loop - posterior mean) / posterior
    SD and ``se_ratio`` = loop SE / posterior SD (near 1 when the sandwich is right)."""
    names, cov = law_cov
    pos = {n: i for i, n in enumerate(names)}
    rows = []

    def row(label, loop, loop_se, samples):
        m, s = float(np.mean(samples)), float(np.std(samples, ddof=1))
        rows.append({"quantity": label, "loop": loop, "loop_se": loop_se,
                     "posterior_mean": m, "posterior_sd": s,
                     "z": (loop - m) / s if loop is not None and s > 0 else None,
                     "se_ratio": (loop_se / s if loop_se is not None and s > 0 else None)})

    per_type = type_draws(d, draws)
    for t, a in _type_rows(d).items():
        if not a.size:
            continue
        g = np.zeros(len(names))
        for j, nm in enumerate(d.names):
            if nm in pos:
                g[pos[nm]] = a[j]
        loop_val = float(np.exp(-a @ d.theta_fit))
        se = float(loop_val * np.sqrt(max(g @ np.asarray(cov) @ g, 0.0))) if names else None
        row(f"cd_scale[{t}]", loop_val, se, per_type[t][0])
    if d.beta_fit is not None:
        b = pos.get("drag_vs_reynolds.beta")
        se = float(np.sqrt(np.asarray(cov)[b, b])) if b is not None else None
        row("beta", d.beta_fit, se, draws["beta"])
    if d.has_q:
        row("q_sd (SD of log q_s)", q_sd, None, draws["tau"])
    row("sigma (sonde layer-mean scatter, m/s)", None, None, draws["sigma"])
    w_rows = []
    if d.has_w and w_profile:
        z_of = {round(z): k for k, z in enumerate(d.z_layers)}
        for z, w, se in zip(w_profile["z_m"], w_profile["w_ms"],
                            w_profile.get("se_total_ms") or w_profile["se_ms"]):
            k = z_of.get(round(z))
            if k is None:
                continue
            s = draws["w"][:, k]
            m, sd = float(np.mean(s)), float(np.std(s, ddof=1))
            w_rows.append({"z_m": z, "loop_w_ms": w, "loop_se_ms": se, "posterior_mean_ms": m,
                           "posterior_sd_ms": sd,
                           "z": (w - m) / sd if sd > 0 else None,
                           "se_ratio": se / sd if se is not None and sd > 0 else None})
    return {"parameters": rows, "w": w_rows, "diagnostics": draws["diagnostics"],
            "held": d.held, "n_cells": int(d.n_cell.size), "n_sondes": int(d.sonde_ids.size)}


def type_draws(d: PosteriorData, draws: dict) -> dict:
    """``{sonde type: (cd_scale draws, beta draws)}``: the law of each type's average sonde
    (its ``drag_scale_by_group`` offsets weighted as its sondes are)."""
    theta = draws.get("theta")
    beta = draws.get("beta")
    out = {}
    for t, a in _type_rows(d).items():
        n = len(next(iter(v for v in draws.values() if isinstance(v, np.ndarray))))
        cd = np.exp(-theta @ a) if a.size else np.ones(n)
        out[t] = (cd, beta if beta is not None else np.zeros(n))
    return out


def type_summary(d: PosteriorData, draws: dict) -> dict:
    """``{sonde type: {"cd_scale_mean", "cd_scale_sd", "beta_mean", "beta_sd"}}`` of the draws
    (NUTS's or the Laplace approximation's): what :func:`widen_law` and the report need."""
    out = {}
    for t, (cd, b) in type_draws(d, draws).items():
        out[t] = {"cd_scale_mean": float(np.mean(cd)), "cd_scale_sd": float(np.std(cd, ddof=1)),
                  "beta_mean": float(np.mean(b)),
                  "beta_sd": float(np.std(b, ddof=1)) if d.beta_fit is not None else 0.0}
    return out


def widen_law(law, post: dict, source: str = "the NUTS posterior"):
    """``law`` (a ``fall.DragLawFile``) with each type's (cd_scale, beta) covariance widened
    to the posterior SDs ``post`` (:func:`type_summary`) where those are larger:
    C -> D C D, D = diag(max(1, SD_post / SE)) (the correlation is the sandwich's; a parameter
    the sandwich has as 0 takes the posterior's variance). The entry says so (``se_from``,
    naming ``source``)."""
    import dataclasses

    laws = {}
    for t, e in law.laws.items():
        e = dict(e)
        if t in post:
            p = post[t]
            sd = np.array([p["cd_scale_sd"], p["beta_sd"]])
            cov = np.asarray(e.get("cov") or np.zeros((2, 2)), float).reshape(2, 2)
            se = np.sqrt(np.maximum(np.diag(cov), 0.0))
            f = np.where(se > 0, np.maximum(1.0, sd / np.where(se > 0, se, 1.0)), 1.0)
            cov = cov * np.outer(f, f)
            for i in range(2):
                if se[i] == 0 and sd[i] > 0:
                    cov[i, i] = sd[i] ** 2
            e.update(cov=cov.tolist(), se_cd_scale=float(np.sqrt(cov[0, 0])),
                     se_beta=float(np.sqrt(cov[1, 1])),
                     se_from=(f"the loop's sonde-clustered sandwich, widened to {source}'s "
                              f"SD where that is larger (factors {f[0]:.2f}, {f[1]:.2f})"),
                     posterior=dict(p))
        laws[t] = e
    return dataclasses.replace(law, laws=laws)
