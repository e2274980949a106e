"""The drag law of measured sondes, per sonde type: fitted through the replay, checked against
the closed-form fit of the loop, written as the `drag_law.yaml` everything loads.

- `fit_types(datasets)`: one `fit.fit_drag_law` per sonde type (ASPEN's setting: RD41, mini,
  ...); a type with fewer than `min_sondes_beta` sondes gets the scale only (beta = 0: two
  sondes cannot tell a Reynolds exponent from their scatter).
- `closed_form_fit(datasets)`: the same law fitted the loop's way - the steady fall speed
  V(rho, mu) of `fall.fall_speed` against every measured sample, no dynamics (the loop's
  `drag_scale` + `drag_vs_reynolds` model and its least-squares fit) - with the same
  sonde-clustered covariance, so the two can be compared within their uncertainties.
- `law_file(fits)`: the `fall.DragLawFile` of the fitted types.
"""
from __future__ import annotations

import numpy as np

from .. import fall as fall_mod
from ..least_squares import clustered_covariance, fit_residual, forward_jacobian
from ..sounding import FallSettings
from .batch import build_batch
from .fit import fit_drag_law

__all__ = ["fit_types", "closed_form_fit", "law_file", "agreement", "type_report",
           "heldout_report"]


def _types(datasets) -> dict[str, list]:
    out: dict[str, list] = {}
    for ds in datasets:
        out.setdefault(str(ds.attrs.get("sonde_type", "") or "unknown"), []).append(ds)
    return out


def fit_types(datasets, *, settings: FallSettings = FallSettings(), model: str = "point",
              re_ref: float = fall_mod.RE_REF, min_sondes_beta: int = 5, progress=None,
              dtype=None, per_sonde: bool = False, sonde_sd: float = 0.05
              ) -> tuple[dict, list]:
    """Fit each sonde type's law (with `per_sonde`, also a factor q_s on each sonde's CD,
    prior ln q_s ~ N(0, sonde_sd^2)). Returns `({type: (DragLawFit, ReplayBatch)}, rejected)`."""
    fits, rejected = {}, []
    for typ, group in sorted(_types(datasets).items()):
        try:
            batch = build_batch(group, model=model, settings=settings, dtype=dtype)
        except ValueError as err:
            rejected.append((typ, str(err), "no_usable_sonde"))
            continue
        rejected += batch.rejected
        reynolds = batch.n >= min_sondes_beta
        cb = None if progress is None else (
            lambda it, loss, s, b, typ=typ: progress(typ, it, loss, s, b))
        fits[typ] = (fit_drag_law(batch, reynolds=reynolds, re_ref=re_ref, progress=cb,
                                  per_sonde=per_sonde, sonde_sd=sonde_sd), batch)
    return fits, rejected


def law_file(fits: dict, source: str, density: str = "dry") -> fall_mod.DragLawFile:
    """The `DragLawFile` of `fit_types`' result (one entry per type)."""
    laws = {}
    re_ref = fall_mod.RE_REF
    for typ, (f, batch) in fits.items():
        se = f.se
        laws[typ] = {"cd_scale": f.cd_scale, "beta": f.beta, "cov": f.cov.tolist(),
                     "se_cd_scale": se[0], "se_beta": se[1], "n_sondes": batch.n}
        re_ref = f.re_ref
    return fall_mod.DragLawFile(laws=laws, re_ref=re_ref, density=density, source=source)


def closed_form_fit(batch, *, re_ref: float = fall_mod.RE_REF, reynolds: bool = True,
                    ) -> dict:
    """The loop's closed-form fit on the SAME samples as the replay fit of `batch`: the
    measured fall speed -vz of every free-fall sample against the steady V(rho, mu) of
    `fall.fall_speed` under (cd_scale, beta), least squares with each sonde weighted equally
    (as the replay fit), covariance clustered by sonde. Returns cd_scale, beta, cov, se."""
    cols = {k: [] for k in ("v", "rho", "mu", "m", "a", "cd", "w", "s")}
    for i, f in enumerate(batch.falls):
        a = batch.params.air
        # the replay's own air: rho and mu of the sonde's sounding at the sample heights
        z0, dz = float(a.z0[i]), float(a.dz[i])
        grid = z0 + dz * np.arange(a.log_rho.shape[1])
        rho = np.exp(np.interp(f.z, grid, np.asarray(a.log_rho[i], float)))
        mu = np.interp(f.z, grid, np.asarray(a.mu[i], float))
        n = f.z.size
        cols["v"].append(-f.vz)
        cols["rho"].append(rho)
        cols["mu"].append(mu)
        for k, v in (("m", f.mass), ("a", f.area), ("cd", f.cd)):
            cols[k].append(np.full(n, v))
        cols["w"].append(np.full(n, 1.0 / np.sqrt(n)))
        cols["s"].append(np.full(n, i))
    c = {k: np.concatenate(v) for k, v in cols.items()}

    def pred(x):
        beta = x[1] if reynolds else 0.0
        law = fall_mod.DragLaw(cd_scale=np.exp(x[0]), beta=beta, re_ref=re_ref,
                               reynolds=reynolds)
        return fall_mod.fall_speed(c["m"], c["rho"], c["a"], c["cd"], c["mu"], law)

    def res(x):
        return (c["v"] - pred(x)) * c["w"]

    x0 = np.array([0.0, 0.0]) if reynolds else np.array([0.0])
    x, _, _ = fit_residual(res, x0, max_iter=200, rtol=1e-15, xtol=1e-12)
    r = res(x)
    J = forward_jacobian(res, x, r)
    S = batch.n
    p = x0.size
    cov_p = clustered_covariance(J, r, [np.flatnonzero(c["s"] == s) for s in range(S)], dof=p)
    cov = np.zeros((2, 2))
    cov[:p, :p] = cov_p
    jac = np.diag([float(np.exp(x[0])), 1.0])
    cov = jac @ cov @ jac
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return {"cd_scale": float(np.exp(x[0])), "beta": float(x[1]) if reynolds else 0.0,
            "cov": cov.tolist(), "se_cd_scale": float(se[0]), "se_beta": float(se[1]),
            "method": "steady fall V(rho, mu) at every measured sample (no dynamics), least "
                      "squares, sondes weighted equally, covariance clustered by sonde"}


def agreement(a: dict, b: dict) -> dict:
    """How far two fits are apart in units of their combined standard error (each
    parameter), treating them as independent (conservative: they share the data)."""
    out = {}
    for k in ("cd_scale", "beta"):
        se = float(np.hypot(a[f"se_{k}"], b[f"se_{k}"]))
        d = a[k] - b[k]
        out[k] = {"difference": d, "combined_se": se,
                  "z": d / se if se > 0 else (0.0 if d == 0 else float("inf"))}
    out["agree_within_2se"] = all(abs(v["z"]) <= 2.0 for v in out.values() if isinstance(v, dict))
    return out


def type_report(fits: dict, re_ref: float = fall_mod.RE_REF) -> dict:
    """Per type of `fit_types`' result: the replay fit, the closed-form fit on the same
    samples, how far apart they are, and the fit sondes' scores under ASPEN's law and the
    fitted one."""
    from .batch import fly
    from .compare import compare

    out = {}
    for typ, (f, b) in fits.items():
        cf = closed_form_fit(b, re_ref=re_ref, reynolds=f.reynolds)
        before, after = (compare(b, fly(b, law))["summary"] for law in (None, f.law()))
        out[typ] = dict(n_sondes=b.n, replay_fit=f.as_dict(), closed_form_fit=cf,
                        agreement=agreement(f.as_dict(), cf), fit_sondes_aspen=before,
                        fit_sondes_fitted=after)
    return out


def heldout_report(batch_read, law, model: str = "point",
                   settings: FallSettings = FallSettings()) -> dict:
    """Held-out sondes (a `dropjax.io.BatchResult`), never fitted: their replay under ASPEN's
    law and under `law` (a `DragLawFile`: each sonde its own type's law), summaries and
    bands, the files used and those rejected with reasons."""
    from .batch import fly
    from .compare import compare

    b = build_batch(batch_read.sondes, model=model, settings=settings)
    res = {name: compare(b, fly(b, lw)) for name, lw in (("aspen", None), ("fitted", law))}
    out = {name: {"summary": r["summary"], "bands": r["bands"]} for name, r in res.items()}
    out["files"] = [f.source for f in b.falls]
    out["rejected"] = [dict(file=e.path, reason=e.reason) for e in batch_read.errors] + \
        [dict(file=s, reason=r) for s, r, _ in b.rejected]
    return out

