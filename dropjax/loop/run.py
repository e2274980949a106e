"""``run_loop``: read the measured falls, run the selection, assemble the report."""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cv import make_folds
from .drag_law import loop_drag_law
from .effects import Model, predict, sonde_factors
from .features import FallSamples, build_samples
from .fit import predict_heldout
from .local import predict_shared_only
from .report import build_report
from .select import run_loop_on_samples
from .settings import LoopError, LoopSettings
from .spectra import residual_spectrum

__all__ = ["LoopResult", "run_loop"]


@dataclass
class LoopResult:
    """What :func:`run_loop` returns: the report, the models, the samples and residuals."""

    report: dict
    model: Model
    baseline: Model
    fit_samples: FallSamples
    holdout_samples: FallSamples | None
    resid_before_fit: np.ndarray
    resid_after_fit: np.ndarray
    resid_before_eval: np.ndarray
    resid_after_eval: np.ndarray
    eval_samples: FallSamples
    spectra: dict = field(default_factory=dict)
    drag_law: object = None  # dropjax.fall.DragLawFile: the final model's drag law per type


def _rejected_list(batch_rejected, errors, loop_rejected) -> list:
    out = []
    codes = {e.path: e.code for e in errors}
    for path, reason in batch_rejected:
        out.append({"path": str(path), "reason": reason, "code": codes.get(str(path), "")})
    for path, reason, code in loop_rejected:
        out.append({"path": str(path), "reason": reason, "code": code})
    return out


def _read(source, kind, mixed, sonde_params, settings: LoopSettings, reference_type=None):
    """Read a batch and build its samples: ``(batch, samples, rejected, kept datasets)``."""
    from ..io import read_batch

    d_kwargs = {"sonde_params": dict(sonde_params)} if sonde_params else None
    res = read_batch(source, kind=kind, mixed=mixed, reference_type=reference_type,
                     d_kwargs=d_kwargs)
    S, rej = build_samples(res.sondes, settings.features)
    kept = {i.source_file for i in S.sondes}
    datasets = [ds for ds in res.sondes if str(ds.attrs.get("source_file", "")
                                               or ds.attrs.get("sonde_id", "?")) in kept]
    return res, S, _rejected_list(res.rejected, res.errors, rej), datasets


def _sonde_type(S: FallSamples) -> dict:
    """The fitting set's most common sonde type (the held-out set must be of it)."""
    keys = Counter((i.mass_kg, i.chute_area_m2, i.drag_coef) for i in S.sondes)
    m_, a_, c_ = keys.most_common(1)[0][0]
    return {"mass_kg": m_, "chute_area_m2": a_, "drag_coef": c_}


def _cv_shared_only(S: FallSamples, cv) -> np.ndarray:
    """The cross-validation's held-out prediction of each sonde with the shared part of its
    fold's model only (no fit at all to the sonde)."""
    pred = np.full(S.n, np.nan)
    for (_, test, mask), m in zip(cv.folds.items, cv.fits):
        pred[mask] = predict_shared_only(m, test)
    return pred


def run_loop(data, holdout=None, settings: LoopSettings = LoopSettings(), *, kind: str = "qc",
             mixed: str = "keep", sonde_params: dict | None = None, log=print) -> LoopResult:
    """Run the loop on measured falls.

    **Arguments:**

    - `data`: the fitting sondes (a file, folder, glob or list of them).
    - `holdout`: optional held-out sondes (same forms; of the fitting set's sonde type when
      `mixed='reject'`); without it the held-out numbers are those of the cross-validation.
    - `settings`: a :class:`LoopSettings`; `kind`, `mixed`, `sonde_params`: reader options
      (``dropjax.io.read_batch``; ``mixed='keep'``, the default, keeps every sonde type: each
      sonde is modelled with its own m, A, CD, and ``drag_scale_by_type`` is a candidate);
      `log`: a callable for progress lines.

    **Returns:** a :class:`LoopResult` (``.report`` is what ``loop_report.json`` holds,
    ``.drag_law`` what ``drag_law.yaml`` holds). Bad
    files are listed, never fatal; fewer than 2 usable fitting sondes raise :class:`LoopError`.
    """
    settings.validate()
    t0 = time.perf_counter()
    S, H, ds_fit, ds_hold, rejected, rejected_h, warnings = _read_batches(
        data, holdout, kind, mixed, sonde_params, settings)
    t_read = time.perf_counter() - t0
    core, model, baseline, cv = run_loop_on_samples(S, H, settings, log=log)
    eval_S = H if H is not None else S
    resid, spectra = _residuals(model, baseline, cv, S, H)
    horiz = {}
    if settings.horizontal:
        from .horizontal import horizontal_residual

        horiz = {"fit": horizontal_residual(ds_fit, g=settings.effects.g)}
        if ds_hold:
            horiz["heldout"] = horizontal_residual(ds_hold, g=settings.effects.g)
    n_folds = len(make_folds(S, settings.criterion.folds, settings.criterion.seed))
    if n_folds < settings.criterion.folds:
        msg = (f"criterion.folds = {settings.criterion.folds} > {n_folds} usable sondes: "
               f"cross-validated leave-one-sonde-out ({n_folds} folds)")
        warnings.append(msg)
        log(msg)
    report = build_report(core=core, settings=settings, data=data, holdout=holdout, kind=kind,
                          mixed=mixed, S=S, H=H, eval_S=eval_S, rejected=rejected,
                          rejected_h=rejected_h, resid=resid, spectra=spectra,
                          horizontal=horiz, warnings=warnings, n_folds=n_folds, t_read=t_read,
                          t_total=time.perf_counter() - t0)
    law = loop_drag_law(model, S, core, source=f"dropjax-loop on {data!r} (effects: "
                        f"{', '.join(model.effects) or 'none'})")
    if settings.posterior_samples > 0:
        law, report["posterior"] = _sampled(model, S, law, core, settings, log)
        sd = {round(r["z_m"]): r["posterior_sd_ms"] for r in report["posterior"]["w"]}
        if sd:   # the w profile's posterior SD beside its stated SEs, in report and file
            post = [sd.get(round(z)) for z in report["w_profile"]["z_m"]]
            report["w_profile"]["se_posterior_ms"] = post
            law.model.setdefault("w_profile", {})["se_posterior_ms"] = post
    elif core.get("laplace"):   # w beside a drag scale: SEs with the w prior's shrinkage
        from .posterior import widen_law

        law = widen_law(law, core["laplace"]["types"], "the Laplace approximation")
    report["drag_law"] = law.as_dict()
    return LoopResult(report=report, model=model, baseline=baseline, fit_samples=S,
                      holdout_samples=H, resid_before_fit=resid["before_fit"],
                      resid_after_fit=resid["after_fit"], resid_before_eval=resid["before_eval"],
                      resid_after_eval=resid["after_eval"], eval_samples=eval_S, spectra=spectra,
                      drag_law=law)


def _read_batches(data, holdout, kind, mixed, sonde_params, settings):
    """The fitting and the held-out samples: ``(S, H, ds_fit, ds_hold, rejected, rejected_h,
    warnings)`` (``H`` None without usable held-out sondes); fewer than 2 usable fitting
    sondes raise :class:`LoopError` naming the rejected files."""
    res, S, rejected, ds_fit = _read(data, kind, mixed, sonde_params, settings)
    warnings = []
    if kind == "both":
        warnings.append("kind = 'both': the D and QC files of one sonde count as two sondes "
                        "(not independent in the cross-validation)")
    if S.n == 0 or len(S.sondes) < 2:
        lines = "; ".join(f"{Path(r['path']).name}: {r['code']}" for r in rejected) or "none"
        raise LoopError(f"data = {data!r}: {len(S.sondes)} usable sonde(s) of "
                        f"{len(res.sondes) + len(res.rejected)} file(s) (need >= 2); "
                        f"rejected: {lines}")
    H, ds_hold, rejected_h = None, [], []
    if holdout not in (None, "", []):
        ref = _sonde_type(S) if mixed == "reject" else None
        _, H, rejected_h, ds_hold = _read(holdout, kind, mixed, sonde_params, settings, ref)
        if H.n == 0:
            warnings.append(f"holdout = {holdout!r}: no usable sonde; evaluated by "
                            "cross-validation instead")
            H = None
        else:
            new_types = sorted(set(H.type_counts()) - set(S.type_counts()))
            if new_types:
                warnings.append(f"holdout: sonde type(s) {new_types} not in the fitting data: "
                                "predicted with the most common fitting type's drag law")
    return S, H, ds_fit, ds_hold, rejected, rejected_h, warnings


def _residuals(model, baseline, cv, S, H):
    """The residuals (measured - model) the report and figures show, before and after, on the
    fitting and the evaluation sondes, and their spectra: ``(resid, spectra)``."""
    eval_S = H if H is not None else S
    resid = {"before_fit": S.meas - predict(baseline, S), "after_fit": S.meas - predict(model, S),
             "before_eval": eval_S.meas - predict(baseline, eval_S),
             "after_eval": ((eval_S.meas - predict_heldout(model, eval_S)) if H is not None
                            else S.meas - cv.pred),
             "after_cv": S.meas - cv.pred,
             "shared_only_eval": eval_S.meas - (predict_shared_only(model, eval_S)
                                                if H is not None else
                                                _cv_shared_only(S, cv))}
    spectra = {key: residual_spectrum(SS, resid[r]) for key, SS, r in (
        ("fit_before", S, "before_fit"), ("fit_after", S, "after_fit"),
        ("heldout_before", eval_S, "before_eval"), ("heldout_after", eval_S, "after_eval"))}
    return resid, spectra


def _sampled(model, S, law, core, settings, log):
    """NUTS draws of the final model (``posterior.sample_posterior``): the comparison table of
    the report and the drag law with its SEs widened to the posterior SDs where larger."""
    from . import posterior

    t0 = time.perf_counter()
    d = posterior.posterior_data(model, S)
    log(f"posterior: NUTS, {settings.posterior_chains} chain(s) x "
        f"({settings.posterior_warmup} warm-up + {settings.posterior_samples}) draws ...")
    draws = posterior.sample_posterior(d, num_warmup=settings.posterior_warmup,
                                       num_samples=settings.posterior_samples,
                                       num_chains=settings.posterior_chains)
    q = sonde_factors(model)
    q_sd = float(np.std(np.log(q[np.unique(S.sonde)]))) if q is not None else None
    sc = law.model["shared_covariance"]
    table = posterior.compare(d, draws, (sc["names"], np.asarray(sc["cov"], float)),
                              core.get("w_profile"), q_sd)
    law = posterior.widen_law(law, posterior.type_summary(d, draws))
    table["seconds"] = time.perf_counter() - t0
    dg = table["diagnostics"]
    log(f"posterior: max R-hat {dg['max_r_hat']:.3f}, min ESS {dg['min_ess']:.0f}, "
        f"{dg['divergences']} divergences; " + "; ".join(
            f"{r['quantity']}: loop SE / posterior SD {r['se_ratio']:.2f}"
            for r in table["parameters"] if r["se_ratio"] is not None))
    return law, table
