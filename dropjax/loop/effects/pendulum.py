"""The ``pendulum`` effect: periodic sonde motion at one frequency, amplitudes per sonde.

a_sj cos(2 pi f t) + b_sj sin(2 pi f t) in windows j (``pendulum_window_s``) of each sonde s;
f shared: the most prominent peak of the mean residual spectrum in ``pendulum_band_hz``,
refined on a fine grid by the variance that windowed sinusoids explain; amplitudes linear (per
sonde, ridge ``pendulum_ridge``). On a held-out sonde the amplitudes are fitted on one parity
of its interleaved time blocks and score the other.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import final

import numpy as np

from ..spectra import peak_prominence, residual_spectrum
from .base import Effect, EffectSettings, LocalState, window_index
from .drag import n_sonde_slots

__all__ = ["Pendulum", "PendulumState", "pendulum_frequency", "pendulum_state"]

_KEY = 1_000_000  # (sonde, window) -> one integer key: sonde * _KEY + window


def _window_coefficients(S, y, f, st: EffectSettings, fit_mask):
    """Per (sonde, window) ridge least-squares sinusoid at ``f`` fitted to ``y`` on
    ``fit_mask``: returns ``(inv, keys, a, b, c, s)`` with ``inv`` the (sonde, window) group of
    each sample and ``c``/``s`` the cos/sin basis."""
    win = window_index(S.t, st)
    key = S.sonde.astype(np.int64) * _KEY + win
    keys, inv = np.unique(key, return_inverse=True)
    ph = 2.0 * np.pi * f * S.t
    c, s_ = np.cos(ph), np.sin(ph)
    w = np.asarray(fit_mask, float)
    m = keys.size
    cnt = np.bincount(inv, w, minlength=m)
    lam = st.pendulum_ridge * np.maximum(cnt, 1.0) / 10.0
    scc = np.bincount(inv, w * c * c, minlength=m) + lam
    sss = np.bincount(inv, w * s_ * s_, minlength=m) + lam
    scs = np.bincount(inv, w * c * s_, minlength=m)
    scy = np.bincount(inv, w * c * y, minlength=m)
    ssy = np.bincount(inv, w * s_ * y, minlength=m)
    det = scc * sss - scs ** 2
    ok = (cnt >= 6) & (det > 1e-12)
    a = np.where(ok, (sss * scy - scs * ssy) / np.where(ok, det, 1.0), 0.0)
    b = np.where(ok, (scc * ssy - scs * scy) / np.where(ok, det, 1.0), 0.0)
    return inv, keys, a, b, c, s_


def _window_fit_predict(S, y, f, st: EffectSettings, fit_mask, pred_mask):
    """The per (sonde, window) sinusoid fitted on ``fit_mask``, evaluated on ``pred_mask``
    (zero elsewhere and where a window has too few fitting samples)."""
    inv, _, a, b, c, s_ = _window_coefficients(S, y, f, st, fit_mask)
    out = np.zeros(S.n)
    out[pred_mask] = (a[inv] * c + b[inv] * s_)[pred_mask]
    return out


def _n_windows(S, st: EffectSettings) -> int:
    return int(window_index(np.max(S.t) if S.n else 0.0, st)) + 1


def pendulum_frequency(model, S, resid):
    """The pendulum frequency from the residual ``resid`` of ``model`` on ``S``: the most
    prominent peak of the mean residual spectrum (ratio to a running median) in the band,
    refined on a fine grid (41 points over +- one spectral bin) by the variance that windowed
    sinusoids explain. Returns ``(f_hz, info)`` (``f_hz`` None, with the reason, when there is
    no spectrum)."""
    st = model.settings
    f, psd, _ = residual_spectrum(S, resid)
    if psd is None:
        return None, {"reason": "no sonde long enough for a spectrum"}
    f0, prominence = peak_prominence(f, psd, st.pendulum_band_hz)
    if f0 is None:
        return None, {"reason": "band outside the spectrum"}
    df = f[1] - f[0]
    best_f, best_gain = f0, -np.inf
    resid = np.asarray(resid, float)
    key = S.sonde * 100000 + window_index(S.t, st)
    _, inv = np.unique(key, return_inverse=True)
    for fc in np.linspace(f0 - df, f0 + df, 41):
        if fc <= 0:
            continue
        ph = 2.0 * np.pi * fc * S.t
        c, s_ = np.cos(ph), np.sin(ph)
        # per (sonde, window) 2x2 normal equations, vectorised with bincount
        scc = np.bincount(inv, c * c)
        sss = np.bincount(inv, s_ * s_)
        scs = np.bincount(inv, c * s_)
        scr = np.bincount(inv, c * resid)
        ssr = np.bincount(inv, s_ * resid)
        det = scc * sss - scs ** 2
        ok = det > 1e-9
        a = np.where(ok, (sss * scr - scs * ssr) / np.where(ok, det, 1), 0.0)
        b = np.where(ok, (scc * ssr - scs * scr) / np.where(ok, det, 1), 0.0)
        gain = float(np.sum(a * scr + b * ssr))
        if gain > best_gain:
            best_gain, best_f = gain, float(fc)
    return best_f, {"f_peak_hz": f0, "prominence": prominence, "f_refined_hz": best_f}


@dataclass(frozen=True)
class PendulumState(LocalState):
    """``pendulum``'s values: the frequency ``f_hz`` (shared, from the residual spectrum) and
    the amplitudes ``a``, ``b`` of cos and sin per sonde index and window (None before the
    first local fit)."""

    f_hz: float | None = None
    a: np.ndarray | None = None
    b: np.ndarray | None = None


def pendulum_state(model) -> PendulumState:
    """The pendulum's values held by ``model`` (an empty state when it has none)."""
    return model.local.get(Pendulum.name) or PendulumState()


@final
class Pendulum(Effect):
    """Periodic sonde motion (see the module docstring). Its values in the model:
    :class:`PendulumState` (``model.local['pendulum']``)."""

    name = "pendulum"
    role = "residual"
    description = ("periodic sonde motion: a sinusoid at the residual spectrum's peak f "
                   "(shared), amplitudes per sonde in windows")
    local_kind = "additive"

    def param_counts(self, model, n_windows_per_sonde: float = 1.0):
        # the frequency; (a, b) per window
        return len(self.shared_names(model)) + 1, 2.0 * n_windows_per_sonde

    def prepare_fit(self, model, S, refit) -> None:
        if pendulum_state(model).f_hz:
            return
        # the frequency from the residual spectrum of the model without the pendulum, which
        # also warm-starts the shared parameters and the per-sonde factors
        base = model.copy()
        base.effects = [e for e in base.effects if e != self.name]
        base = refit(base)
        f_hz, _ = pendulum_frequency(base, S, S.meas - base.predict(S))
        model.local[self.name] = dataclasses.replace(pendulum_state(model), f_hz=f_hz)
        for k in base.shared:
            model.shared[k] = base.shared[k]
        for k, v in base.local.items():   # the other local effects' values (q_s)
            if k != self.name:
                model.local[k] = v

    def ensure_local(self, model, S) -> None:
        n_sondes = n_sonde_slots(S)
        nw = max(_n_windows(S, model.settings), 1)
        st = pendulum_state(model)
        if st.a is None or st.a.shape[0] < n_sondes or st.a.shape[1] < nw:
            a = np.zeros((n_sondes, nw))
            b = np.zeros((n_sondes, nw))
            if st.a is not None:
                r, c = st.a.shape
                a[:r, :c], b[:r, :c] = st.a, st.b
            model.local[self.name] = dataclasses.replace(st, a=a, b=b)

    def local_ready(self, model) -> bool:
        return bool(pendulum_state(model).f_hz)

    def local_value(self, model, S):
        st = pendulum_state(model)
        if not st.f_hz or st.a is None:
            return None
        win = np.clip(window_index(S.t, model.settings), 0, st.a.shape[1] - 1)
        ph = 2.0 * np.pi * st.f_hz * S.t
        return st.a[S.sonde, win] * np.cos(ph) + st.b[S.sonde, win] * np.sin(ph)

    def fit_local(self, model, S, V, y, fit_mask, sondes):
        st = pendulum_state(model)
        inv, keys, a, b, c, s_ = _window_coefficients(S, y, st.f_hz, model.settings, fit_mask)
        son, wi = keys // _KEY, keys % _KEY
        keep = np.isin(son, sondes)
        st.a[np.ix_(sondes, np.arange(st.a.shape[1]))] = 0.0
        st.b[np.ix_(sondes, np.arange(st.b.shape[1]))] = 0.0
        st.a[son[keep], wi[keep]] = a[keep]
        st.b[son[keep], wi[keep]] = b[keep]
        return a[inv] * c + b[inv] * s_

    def finish_local_fit(self, model, S, fit_mask, sondes) -> None:
        """No population values (a new sonde's pendulum is not predicted)."""

    def heldout_value(self, model, S, V, add, base):
        f_hz = pendulum_state(model).f_hz
        if not f_hz:
            return None
        y = S.meas - base
        pend = np.zeros(S.n)
        for blk in (0, 1):
            pend += _window_fit_predict(S, y, f_hz, model.settings, S.block == blk,
                                        S.block != blk)
        return pend

    def to_new_sonde(self, model, S) -> None:
        model.effects = [e for e in model.effects if e != self.name]

    def population_factor(self, model) -> None:
        return None

    def params_report(self, model) -> dict:
        out = self.shared_params_report(model)
        st = pendulum_state(model)
        out["frequency_hz"] = st.f_hz
        out["period_s"] = (1.0 / st.f_hz) if st.f_hz else None
        if st.a is not None:
            amp = np.hypot(st.a, st.b)
            out["mean_amplitude_ms"] = float(np.mean(amp[amp > 0])) if (amp > 0).any() else 0.0
        out["window_s"] = model.settings.pendulum_window_s
        return out
