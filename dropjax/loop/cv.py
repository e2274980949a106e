"""Cross-validation by sonde and the criterion's gains.

K-fold cross-validation by sonde: a fold's sondes are held out whole, the model is fitted on
the other sondes and predicts the held-out ones (``fit.predict_heldout`` with
``factors=False``: per-sonde factors are not fitted to a held-out sonde at all, so the shared
part is what is scored; per-sonde additive terms such as the pendulum's amplitudes are fitted
on other samples of the held-out sonde than they score). Residuals at 2-4 Hz are
strongly autocorrelated, so samples are not independent; sondes are, and the gains are judged
across sondes: per held-out sonde the MSE of its residual, score = mean over sondes of
log MSE_s, gain = mean over sondes of log(MSE_s current / MSE_s candidate) with the SE of the
per-sonde log ratios (or the mean difference of the innovations' negative log-likelihood).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .effects import noise_nll
from .features import FallSamples
from .fit import fit_model, predict_heldout

__all__ = ["CVResult", "Folds", "cross_validate", "gain", "make_folds", "score"]


def make_folds(S: FallSamples, k: int, seed: int = 0):
    """Sonde folds: a seeded permutation of the sondes dealt round-robin into ``k`` folds
    (leave-one-sonde-out when there are no more sondes than folds)."""
    ids = np.array(sorted(int(s) for s in S.sonde_ids))
    k = min(k, ids.size)
    perm = np.random.default_rng(seed).permutation(ids)
    return [sorted(perm[i::k].tolist()) for i in range(k)]


class Folds:
    """The training and test samples of each fold of ``folds`` (lists of sonde indices)."""

    def __init__(self, S: FallSamples, folds):
        self.S = S
        self.folds = folds
        self.items = []
        for f in folds:
            test_mask = np.isin(S.sonde, f)
            self.items.append((S.mask(~test_mask), S.mask(test_mask), test_mask))


@dataclass
class CVResult:
    """Held-out predictions of a cross-validation, the fold fits and the per-sonde sums."""

    pred: np.ndarray
    nll: np.ndarray
    fits: list
    sse: dict
    n: dict
    nll_sum: dict
    nll_n: dict
    folds: Folds | None = None  # the folds it was run on

    @property
    def mse(self) -> float:
        """Pooled held-out mean squared residual (m^2/s^2)."""
        return float(sum(self.sse.values()) / max(sum(self.n.values()), 1))

    @property
    def rms(self) -> float:
        """Pooled held-out RMS residual (m/s)."""
        return float(np.sqrt(self.mse))

    @property
    def mean_nll(self) -> float:
        """Mean held-out negative log-likelihood of the innovations per sample."""
        return float(sum(self.nll_sum.values()) / max(sum(self.nll_n.values()), 1))


def cross_validate(folds: Folds, inits: list) -> CVResult:
    """Fit ``inits[k]`` (a model, warm start) on fold k's training sondes and predict its
    held-out sondes; per-sonde held-out SSE and noise log-likelihood."""
    S = folds.S
    pred = np.full(S.n, np.nan)
    nll = np.full(S.n, np.nan)
    fits = []
    for (train, test, mask), init in zip(folds.items, inits):
        m = fit_model(init, train)
        p = predict_heldout(m, test, factors=False)
        pred[mask] = p
        nll[mask] = noise_nll(test.meas - p, test, m.noise)
        fits.append(m)
    r = S.meas - pred
    sse, n, ns, nn = {}, {}, {}, {}
    for s, idx in S.sonde_slices().items():
        rr = r[idx]
        ok = np.isfinite(rr)
        sse[s], n[s] = float(np.sum(rr[ok] ** 2)), int(ok.sum())
        ll = nll[idx]
        okl = np.isfinite(ll)
        ns[s], nn[s] = float(np.sum(ll[okl])), int(okl.sum())
    return CVResult(pred, nll, fits, sse, n, ns, nn, folds)


def _per_sonde(res: CVResult, what: str) -> dict:
    if what == "mse":
        return {s: res.sse[s] / res.n[s] for s in res.sse if res.n.get(s, 0) > 0}
    return {s: res.nll_sum[s] / res.nll_n[s] for s in res.nll_sum if res.nll_n.get(s, 0) > 0}


def _mean_se(d: np.ndarray) -> tuple[float, float]:
    if d.size == 0:
        return 0.0, float("inf")
    mean = float(np.mean(d))
    if d.size < 2:
        return mean, float("inf")
    return mean, float(np.std(d, ddof=1) / np.sqrt(d.size))


def gain(cur: CVResult, cand: CVResult, what: str = "mse") -> tuple[float, float]:
    """Mean over sondes of the gain of ``cand`` over ``cur`` and its standard error:
    log(MSE_s cur / MSE_s cand) for ``what='mse'``, the mean NLL difference for ``'nll'``."""
    a, b = _per_sonde(cur, what), _per_sonde(cand, what)
    keys = [s for s in a if s in b]
    if what == "mse":
        d = np.array([np.log(max(a[s], 1e-300) / max(b[s], 1e-300)) for s in keys])
    else:
        d = np.array([a[s] - b[s] for s in keys])
    return _mean_se(d)


def score(res: CVResult) -> float:
    """The CV score: mean over sondes of log MSE_s (lower is better)."""
    v = list(_per_sonde(res, "mse").values())
    return float(np.mean(np.log(np.maximum(v, 1e-300)))) if v else float("nan")
