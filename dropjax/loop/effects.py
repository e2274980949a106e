"""Candidate effects of the fall model, and the model they compose.

The model's fall speed (m/s, positive down) for sample i of sonde s is built in stages:

1. density ``rho``: the model's density source (``dry`` = p / (R_d T) from the data, the
   baseline; ``moist`` after ``humidity``; ``isa`` / ``constant`` are baseline variants that
   ``air_density`` replaces by the data's dry density);
2. effective gravity ``g_eff = g`` or, with ``vertical_acceleration``, ``g + z''`` (Eq. 19;
   z'' is the smoothed measured d vz / dt; ``dropjax.fall.effective_gravity``);
3. drag: ``K = m / (CD A)`` from the file, times ``exp(log_c)`` (``drag_scale``), and with
   ``drag_vs_reynolds`` CD = CD_file exp(-log_k) (Re / Re_ref)^beta, Re = rho V d / mu(T)
   (d = sqrt(4 A / pi), Sutherland's mu), solved in closed form:
   V^(2 + beta) = (2 g_eff K / rho) (rho d / (mu Re_ref))^(-beta) (the law of
   ``dropjax.fall.fall_speed`` with the ``DragLaw`` cd_scale = exp(-(log_c + log_k)), beta,
   re_ref, evaluated in log space by ``dropjax.fall.fall_speed_from_log_k``);
4. per-sonde factor ``q_s`` on V (``sonde_drag_scatter``);
5. additive terms: minus the vertical air motion w(z) in height layers shared by the sondes
   (``vertical_air_motion``: -vz = V - w), ``A exp(-t / tau)`` (``release_transient``) and
   ``a_sj cos(2 pi f t) + b_sj sin(2 pi f t)`` in windows j of each sonde (``pendulum``, f from
   the residual spectrum's peak, shared).

``gps_noise`` changes the noise model (the likelihood), not the mean: the residual is AR(1)
(red: air motion and model error) in the baseline and AR(1) + white noise (an ARMA(1,1))
with it.

Parameters are *shared* (fitted on the fitting sondes and used unchanged on held-out sondes)
or *local* (one set per sonde: ``q_s``, the pendulum's amplitudes; on a held-out sonde they are
fitted on one half of its interleaved time blocks and scored on the other half).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .. import fall
from ..constants import G
from .features import Samples

__all__ = [
    "EFFECTS",
    "EFFECT_NAMES",
    "Effect",
    "EffectSettings",
    "Model",
    "layer_index",
    "predict",
    "predict_parts",
]


@dataclass(frozen=True)
class EffectSettings:
    """Fixed choices of the candidate effects (not fitted)."""

    g: float = G
    layer_m: float = 500.0          # vertical_air_motion layer depth (the w_profile grid)
    z_top_m: float = 15000.0        # top of the layer grid (set from the fitting data)
    re_ref: float = 2.0e5           # drag_vs_reynolds reference Reynolds number
    w_ridge: float = 1e-4           # ridge on the layer w (fraction of the data weight)
    transient_taus_s: tuple = (2.0, 8.0, 30.0)   # release_transient multi-start of tau
    transient_tau_max_s: float = 60.0  # upper bound of tau: a transient, not a height trend
    transient_t0_s: float = 0.0     # A is the transient at this time since release (set by the
    #                                 loop to the median first usable sample time)
    pendulum_band_hz: tuple = (0.1, 0.9)
    pendulum_window_s: float = 60.0
    pendulum_ridge: float = 1e-2    # ridge on the windowed amplitudes (fraction of the data)
    scatter_ridge: float = 1e-3     # ridge pulling q_s to 1 (fraction of the sonde's data)
    g_eff_min: float = 0.05         # g + z'' clipped at this fraction of g

    def n_layers(self) -> int:
        return max(1, int(np.ceil(self.z_top_m / self.layer_m)))

    def layer_edges(self) -> np.ndarray:
        return np.arange(self.n_layers() + 1) * self.layer_m


def layer_index(z, settings: EffectSettings) -> np.ndarray:
    return np.clip((np.asarray(z) // settings.layer_m).astype(int), 0, settings.n_layers() - 1)


@dataclass(frozen=True)
class Effect:
    """A candidate effect: its name, how it is represented, and its parameters.

    ``role``: 'density' (switches the model's density source), 'fall_speed' (changes the
    model's fall speed), 'residual' (adds to it), 'noise' (changes the likelihood only).
    ``shared_names(model)``/``init``/``bounds`` describe the shared parameters; ``local``
    says whether it has per-sonde parameters."""

    name: str
    role: str
    description: str
    local: bool = False

    # ----- applicability
    def applicable(self, model: Model) -> tuple[bool, str]:
        if self.name in model.effects:
            return False, "already in the model"
        if self.name == "air_density":
            if model.density in ("dry", "moist"):
                return False, (f"in the baseline: the model already uses the data's density "
                               f"({model.density}); see the ablation in the report")
            return True, ""
        if self.name == "humidity":
            if model.density == "moist":
                return False, "in the baseline (moist density)"
            if model.density != "dry":
                return False, (f"needs the data's density (model density: {model.density}); "
                               "add air_density first")
            return True, ""
        if self.name == "drag_scale" and "drag_vs_reynolds" in model.effects \
                and "drag_scale" not in model.effects:
            return False, "nested in drag_vs_reynolds (which has its own scale)"
        return True, ""

    # ----- shared parameters
    def shared_names(self, model: Model) -> list[str]:
        if self.name == "drag_scale":
            return ["log_c"]
        if self.name == "drag_vs_reynolds":
            return ["beta"] if "drag_scale" in model.effects else ["log_k", "beta"]
        if self.name == "vertical_air_motion":
            return [f"w_{k}" for k in range(model.settings.n_layers())]
        if self.name == "release_transient":
            return ["A", "log_tau"]
        return []

    def init(self, model: Model) -> np.ndarray:
        n = len(self.shared_names(model))
        if self.name == "release_transient":
            return np.array([0.0, np.log(8.0)])
        return np.zeros(n)

    def bounds(self, model: Model) -> tuple[np.ndarray, np.ndarray]:
        names = self.shared_names(model)
        st_tau_max = model.settings.transient_tau_max_s
        lo, hi = [], []
        for nm in names:
            if nm in ("log_c", "log_k") or nm == "beta":
                lo.append(-1.5), hi.append(1.5)
            elif nm.startswith("w_"):
                lo.append(-15.0), hi.append(15.0)
            elif nm == "A":
                lo.append(-60.0), hi.append(60.0)
            elif nm == "log_tau":
                lo.append(np.log(0.3)), hi.append(np.log(st_tau_max))
        return np.array(lo, float), np.array(hi, float)

    def param_counts(self, model: Model, n_windows_per_sonde: float = 1.0) -> tuple[int, float]:
        """``(shared, local per sonde)`` parameters the effect adds."""
        n = len(self.shared_names(model))
        if self.name == "sonde_drag_scatter":
            return n, 1.0
        if self.name == "pendulum":
            return n + 1, 2.0 * n_windows_per_sonde  # the frequency; (a, b) per window
        if self.name == "gps_noise":
            return n + 1, 0.0  # the MA term (white-noise variance)
        return n, 0.0

    def n_params(self, model: Model, n_sondes: int = 1, n_windows_per_sonde: float = 1.0
                 ) -> float:
        """Effective parameter count (for parsimony): shared + local per sonde x sondes."""
        a, b = self.param_counts(model, n_windows_per_sonde)
        return a + b * n_sondes


_DESC = {
    "air_density": "density from the data (p, T) instead of a constant or the ISA",
    "humidity": "moist density (Bolton e_s, RH from the file) instead of dry",
    "drag_scale": "one factor c on m/(CD A), shared by the sondes: V -> sqrt(c) V",
    "drag_vs_reynolds": "CD = CD_file / k (Re/Re_ref)^beta, Re = rho V d / mu(T) (Sutherland)",
    "vertical_air_motion": "mean vertical air motion w in height layers, shared by the sondes: "
                           "-vz = V - w(z)",
    "vertical_acceleration": "the z'' term of Eq. 19: V = sqrt(2 m (g + z'') / (rho CD A))",
    "pendulum": "periodic sonde motion: a sinusoid at the residual spectrum's peak f (shared), "
                "amplitudes per sonde in windows",
    "release_transient": "A exp(-(t - t0) / tau) after release, shared by the sondes",
    "gps_noise": "white measurement noise on vz: the residual's noise model AR(1) -> "
                 "AR(1) + white (ARMA(1,1)); changes the likelihood, not the mean",
    "sonde_drag_scatter": "a fall-speed factor q_s per sonde (manufacturing/chute scatter), "
                          "fitted on part of each sonde",
}
_ROLE = {"air_density": "density", "humidity": "density", "drag_scale": "fall_speed",
         "drag_vs_reynolds": "fall_speed", "vertical_acceleration": "fall_speed",
         "sonde_drag_scatter": "fall_speed", "vertical_air_motion": "residual",
         "pendulum": "residual", "release_transient": "residual", "gps_noise": "noise"}
EFFECT_NAMES = tuple(_DESC)
EFFECTS: dict[str, Effect] = {
    n: Effect(n, _ROLE[n], _DESC[n], local=n in ("sonde_drag_scatter", "pendulum"))
    for n in EFFECT_NAMES}


@dataclass
class Model:
    """Baseline plus effects. ``shared`` maps effect -> parameter array; ``q`` (per sonde
    index) and ``pend_a``/``pend_b`` (per sonde index and window) are the local parameters;
    ``pendulum_f`` the pendulum frequency (Hz); ``noise`` the residual noise model."""

    settings: EffectSettings
    base_density: str = "dry"
    density: str = "dry"
    effects: list = field(default_factory=list)
    shared: dict = field(default_factory=dict)
    q: np.ndarray | None = None
    pend_a: np.ndarray | None = None
    pend_b: np.ndarray | None = None
    pendulum_f: float | None = None
    q_pop: float = 1.0  # population (geometric) mean of q_s: the factor of a new sonde
    noise: dict = field(default_factory=lambda: {"kind": "ar1"})

    def copy(self) -> Model:
        c = dataclasses.replace(self)
        c.effects = list(self.effects)
        c.shared = {k: np.array(v, float) for k, v in self.shared.items()}
        for k in ("q", "pend_a", "pend_b"):
            v = getattr(self, k)
            setattr(c, k, None if v is None else np.array(v, float))
        c.noise = dict(self.noise)
        return c

    def with_effect(self, name: str) -> Model:
        """A copy with ``name`` added (parameters at their initial values)."""
        eff = EFFECTS[name]
        c = self.copy()
        if name == "air_density":
            c.density = "dry"
        elif name == "humidity":
            c.density = "moist"
        shared = eff.init(c)
        c.effects.append(name)
        if shared.size:
            c.shared[name] = shared
        if name == "gps_noise":
            c.noise = {"kind": "arma11"}
        return c

    def has(self, name: str) -> bool:
        return name in self.effects

    @property
    def has_local(self) -> bool:
        return self.has("sonde_drag_scatter") or self.has("pendulum")

    def shared_layout(self) -> list[tuple[str, list[str]]]:
        return [(n, EFFECTS[n].shared_names(self)) for n in self.effects
                if EFFECTS[n].shared_names(self)]

    def pack(self) -> np.ndarray:
        parts = [np.asarray(self.shared[n], float) for n, _ in self.shared_layout()]
        return np.concatenate(parts) if parts else np.zeros(0)

    def unpack(self, x) -> None:
        i = 0
        for n, names in self.shared_layout():
            self.shared[n] = np.array(x[i:i + len(names)], float)
            i += len(names)

    def bounds(self):
        lo, hi = [], []
        for n, _ in self.shared_layout():
            a, b = EFFECTS[n].bounds(self)
            lo.append(a), hi.append(b)
        if not lo:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(lo), np.concatenate(hi)

    def n_params(self, n_sondes: int = 1, n_windows_per_sonde: float = 1.0) -> float:
        return sum(EFFECTS[n].n_params(self, n_sondes, n_windows_per_sonde)
                   for n in self.effects)

    def params_report(self, name: str, n_sondes_local=None) -> dict:
        """Human-readable fitted parameters of one effect."""
        out: dict = {}
        if name in self.shared:
            v = self.shared[name]
            names = EFFECTS[name].shared_names(self)
            for nm, val in zip(names, v):
                if not nm.startswith("w_"):
                    out[nm] = float(val)
        if name == "drag_scale":
            c = float(np.exp(self.shared[name][0]))
            out.update(c=c, fall_speed_factor=float(np.sqrt(c)),
                       cd_effective_for_cd_0p61=0.61 / c)
        elif name == "drag_vs_reynolds":
            out["re_ref"] = self.settings.re_ref
            if "log_k" in out:
                out["k"] = float(np.exp(out["log_k"]))
                out["cd_at_re_ref_for_cd_0p61"] = 0.61 / out["k"]
        elif name == "vertical_air_motion":
            e = self.settings.layer_edges()
            out["layer_m"] = self.settings.layer_m
            out["z_m"] = [float(x) for x in 0.5 * (e[:-1] + e[1:])]
            out["w_ms"] = [float(x) for x in self.shared[name]]
        elif name == "release_transient":
            out["tau_s"] = float(np.exp(out.pop("log_tau")))
            out["t0_s"] = self.settings.transient_t0_s
            out["form"] = ("A exp(-max(t - t0, 0) / tau) added to the fall speed (A > 0: "
                           "faster); t0 = median first usable sample time of the fitting sondes")
        elif name == "pendulum":
            out["frequency_hz"] = self.pendulum_f
            out["period_s"] = (1.0 / self.pendulum_f) if self.pendulum_f else None
            if self.pend_a is not None:
                amp = np.hypot(self.pend_a, self.pend_b)
                out["mean_amplitude_ms"] = float(np.mean(amp[amp > 0])) if (amp > 0).any() \
                    else 0.0
            out["window_s"] = self.settings.pendulum_window_s
        elif name == "sonde_drag_scatter" and self.q is not None:
            q = self.q[np.isfinite(self.q)]
            out.update(q_population=float(self.q_pop),
                       k_population=float(self.q_pop ** 2),
                       q_sd=float(np.std(np.log(q))) if q.size else None,
                       q_min=float(np.min(q)), q_max=float(np.max(q)),
                       note="fall speed = q_s V; a sonde without its own fit gets q_population; "
                            "k = q^2 is the factor on m/(CD A) (where V ~ sqrt(m/(CD A)))")
        elif name == "gps_noise":
            out.update({k: v for k, v in self.noise.items() if k != "kind"})
        elif name == "air_density":
            out["density"] = "dry (p, T from the data)"
        elif name == "humidity":
            out["density"] = "moist (p, T, RH from the data)"
        elif name == "vertical_acceleration":
            out["g_eff"] = "g + smoothed d vz / dt"
        return out


def _window_index(t, settings: EffectSettings) -> np.ndarray:
    return np.floor(np.asarray(t) / settings.pendulum_window_s).astype(int)


def predict_parts(model: Model, S: Samples):
    """``(V, add, pend)``: the drag fall speed before the per-sonde factor, the shared additive
    terms, and the pendulum term (zeros where absent). The fall speed is
    ``q[sonde] * V + add + pend``."""
    st = model.settings
    rho = S.rho(model.density)
    if model.has("vertical_acceleration"):
        geff = fall.effective_gravity(st.g, S.az, st.g_eff_min)
    else:
        geff = np.full(S.n, st.g)
    # the drag law of dropjax.fall in log space (the fitted log-scales add): K = m / (CD A)
    # times exp(log_c) (drag_scale) and exp(log_k) (drag_vs_reynolds' own scale), i.e. the
    # DragLaw cd_scale = exp(-(log_c + log_k)), beta, re_ref = settings.re_ref
    log_k = np.log(fall.mass_ratio(S.mass, S.cd, S.area))
    if model.has("drag_scale"):
        log_k = log_k + model.shared["drag_scale"][0]
    if model.has("drag_vs_reynolds"):
        p = model.shared["drag_vs_reynolds"]
        V = fall.fall_speed_from_log_k(log_k, rho, geff, log_scale=p[0] if p.size == 2 else 0.0,
                                       area=S.area, mu=S.mu, beta=p[-1], re_ref=st.re_ref)
    else:
        V = fall.fall_speed_from_log_k(log_k, rho, geff)
    add = np.zeros(S.n)
    if model.has("vertical_air_motion"):
        add -= model.shared["vertical_air_motion"][layer_index(S.z, st)]
    if model.has("release_transient"):
        A, log_tau = model.shared["release_transient"]
        # held at A before t0 (no extrapolation into the unobserved start of the release)
        add += A * np.exp(-np.maximum(S.t - st.transient_t0_s, 0.0) / np.exp(log_tau))
    pend = np.zeros(S.n)
    if model.has("pendulum") and model.pendulum_f and model.pend_a is not None:
        win = _window_index(S.t, st)
        win = np.clip(win, 0, model.pend_a.shape[1] - 1)
        ph = 2.0 * np.pi * model.pendulum_f * S.t
        pend = model.pend_a[S.sonde, win] * np.cos(ph) + model.pend_b[S.sonde, win] * np.sin(ph)
    return V, add, pend


def predict(model: Model, S: Samples) -> np.ndarray:
    """The model's fall speed (m/s, positive down) at every sample."""
    V, add, pend = predict_parts(model, S)
    if model.has("sonde_drag_scatter") and model.q is not None:
        V = V * model.q[S.sonde]
    return V + add + pend
