"""The paper's retrievals on one measured sonde, with an uncertainty for every w.

`retrieve_sonde(ds, law)` takes a dataset in the readers' layout (`dropjax.io`) and returns, at
every sample with finite height, p, T and vz (after `skip_start_s` of the vz record, falling
faster than `min_fall_speed`):

- vertical wind, m/s (`W_METHODS`):
  - `conventional`: ASPEN's w = z' + sqrt(2 m g / (rho_dry CD A)) with the file's m, A, CD and
    ASPEN's dry density p / (287.0 T) (reproduces the file's `w_wind`);
  - `eq19_no_accel`: w = z' + V(rho, mu) under the drag law (`fall.fall_speed`);
  - `eq19`: Li & Miller's Eq. 19 under the drag law, w = z' + V(rho, mu, g + z''), z'' the
    derivative of the smoothing spline of vz (`derivatives.py`, period `period_s`);
- horizontal wind: `aspen` (the file's u, v: QC files) and, where the file has the sonde's own
  GPS velocity (D files), `raw` (u = x'), `find1` (u = x' - x'' z'/g) and `find2` (Eq. 15,
  u = x' + x'' (w - z')/(z'' + g), with w from `eq19`), x'' from the spline of x';
- `w_sigma_<method>`: the 1-sigma uncertainty, from the GPS vertical-velocity noise
  `vz_sigma_ms` (white), its effect through z'' (the spline's noise gain) and the drag law's
  parameter covariance (cd_scale, beta), propagated with `jax.jacfwd`. The drag-law part is
  systematic (the same for every sample of a type): `w_sigma_law_<method>` reports it apart,
  so that averages over samples keep it whole.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import fall
from ..atmosphere import R_DRY_ASPEN_QC, rho_dry, rho_moist, sutherland_mu
from ..constants import G
from ..sounding import fall_model_settings, heights
from .derivatives import derivative_noise_gain, smooth_and_derivative

__all__ = ["RetrieveSettings", "W_METHODS", "U_METHODS", "retrieve_sonde", "RetrievalError"]

W_METHODS = ("conventional", "eq19_no_accel", "eq19")
U_METHODS = ("aspen", "raw", "find1", "find2")


class RetrievalError(ValueError):
    """A sonde that cannot be retrieved: `source`, `reason` (names the field and value),
    `code`."""

    def __init__(self, source: str, reason: str, code: str = "unusable"):
        self.source, self.reason, self.code = str(source), reason, code
        super().__init__(f"{source}: {reason}")


@dataclasses.dataclass(frozen=True)
class RetrieveSettings:
    """How the samples are chosen, differentiated and their noise assumed."""

    skip_start_s: float = 10.0   # first seconds of the vz record left out (filter edge)
    min_fall_speed: float = 2.0  # m/s
    min_samples: int = 50
    period_s: float = 5.0        # half-response period of the track's smoothing spline
    max_gap_s: float = 2.0       # a longer dropout starts a new spline segment
    vz_sigma_ms: float = 0.1     # white noise of the GPS vertical velocity (1 sigma)
    humidity: str = "dry"        # density of the drag law: dry (ASPEN's) or moist
    r_dry: float = R_DRY_ASPEN_QC
    g: float = G
    g_eff_min: float = 0.05      # g + z'' floored at this fraction of g


def _col(ds, name):
    if name in ds:
        return np.asarray(ds[name].values, float)
    return np.full(ds.sizes["time"], np.nan)


def _fall_speed_and_grad(mass, rho, area, cd, mu, geff, law: fall.DragLaw):
    """V and dV/d(cd_scale, beta), dV/d(g_eff) at every sample (JAX, forward mode)."""
    def v(theta, geff_):
        lw = fall.DragLaw(cd_scale=theta[0], beta=theta[1], re_ref=law.re_ref, reynolds=True)
        return fall.fall_speed(mass, rho, area, cd, mu, lw, g=geff_)

    theta = jnp.asarray([float(law.cd_scale), float(law.beta)])
    g_ = jnp.asarray(geff)
    vals = v(theta, g_)
    jt = jax.jacfwd(v, argnums=0)(theta, g_)           # (n, 2)
    _, dg = jax.jvp(lambda gg: v(theta, gg), (g_,), (jnp.ones_like(g_),))
    return np.asarray(vals), np.asarray(jt), np.asarray(dg)


def retrieve_sonde(ds, law: fall.DragLaw, cov=None,
                   settings: RetrieveSettings = RetrieveSettings()) -> dict:
    """All retrievals of one sonde (see the module docstring). `law`: the drag law of its type
    (`fall.DragLaw.paper()` for ASPEN's); `cov`: 2 x 2 covariance of (cd_scale, beta) or None.

    **Returns:** dict of NumPy arrays over the usable samples (`t`, `z`, `p`, `T`, `rho`, `vz`,
    `az`, `w_<method>`, `w_sigma_<method>`, `w_sigma_law_<method>`, `u_<method>`,
    `v_<method>`, `w_aspen_file`) and `info` (the sonde's settings, counts, methods present).
    Raises `RetrievalError` (no fall-model settings, too few samples)."""
    st = settings
    a = ds.attrs
    src, m, area, cd = fall_model_settings(ds, RetrievalError)
    t = np.asarray(ds["time"].values, float)
    z, p, T, vz = heights(ds), _col(ds, "p"), _col(ds, "T"), _col(ds, "vz")
    rh = np.clip(np.where(np.isfinite(_col(ds, "rh")), _col(ds, "rh"), 0.0), 0.0, 1.0)
    okv = np.isfinite(vz)
    if not okv.any():
        raise RetrievalError(src, "vz: no finite vertical velocity", "all_nan")
    _, az_all = smooth_and_derivative(t, vz, st.period_s, st.max_gap_s)
    ok = okv & np.isfinite(z) & np.isfinite(p) & np.isfinite(T) & (p > 0) & (T > 0)
    ok &= t >= t[okv][0] + st.skip_start_s
    ok &= -vz > st.min_fall_speed
    if int(a.get("partial_fall", 0) or 0):
        ok &= t >= float(a.get("valid_from_time", -np.inf))
    if ok.sum() < st.min_samples:
        raise RetrievalError(src, f"{int(ok.sum())} usable samples (finite z, p, T, vz; "
                                  f"{st.skip_start_s:g} s after the first vz; falling faster "
                                  f"than {st.min_fall_speed:g} m/s) < {st.min_samples}",
                             "too_few_samples")
    i = np.flatnonzero(ok)
    t, z, p, T, vz, rh, az = t[i], z[i], p[i], T[i], vz[i], rh[i], az_all[i]
    rho_d = rho_dry(p, T, st.r_dry)
    rho = rho_d if st.humidity == "dry" else rho_moist(p, T, rh)
    mu = sutherland_mu(T)
    out = {"t": t, "z": z, "p": p, "T": T, "rho": rho, "vz": vz, "az": az,
           "w_aspen_file": _col(ds, "w_aspen")[i]}
    # conventional: ASPEN's own law and density, the file's z' as it is
    out["w_conventional"] = vz + fall.terminal_speed(m, rho_d, area, cd, st.g)
    cov = np.zeros((2, 2)) if cov is None else np.asarray(cov, float)
    acc_ok = np.isfinite(az)
    geff = fall.effective_gravity(st.g, np.where(acc_ok, az, 0.0), st.g_eff_min)
    spacing = float(np.median(np.diff(t))) if t.size > 1 else 0.5
    sig_az = st.vz_sigma_ms * derivative_noise_gain(st.period_s, spacing)
    for name, g_used in (("eq19_no_accel", np.full(t.shape, st.g)), ("eq19", geff)):
        V, jt, dg = _fall_speed_and_grad(m, rho, area, cd, mu, g_used, law)
        w = vz + V
        if name == "eq19":
            w = np.where(acc_ok, w, np.nan)
        law_var = np.einsum("ni,ij,nj->n", jt, cov, jt)
        noise_var = st.vz_sigma_ms ** 2 + ((dg * sig_az) ** 2 if name == "eq19" else 0.0)
        out[f"w_{name}"] = w
        out[f"w_sigma_law_{name}"] = np.sqrt(np.maximum(law_var, 0.0))
        out[f"w_sigma_{name}"] = np.sqrt(noise_var + np.maximum(law_var, 0.0))
    out["w_sigma_law_conventional"] = np.zeros(t.shape)
    out["w_sigma_conventional"] = np.full(t.shape, st.vz_sigma_ms)
    methods_u = _horizontal(ds, i, t, vz, az, out["w_eq19"], st, out)
    info = {"source_file": src, "sonde_type": str(a.get("sonde_type", "")), "file_kind":
            str(a.get("file_kind", "")), "mass_kg": m, "chute_area_m2": area, "drag_coef": cd,
            "n_samples": int(t.size), "z_top_m": float(np.max(z)), "z_bottom_m": float(np.min(z)),
            "horizontal_methods": methods_u, "drag_law": law.as_dict(),
            "sigma_az_ms2": sig_az}
    out["info"] = info
    return out


def _horizontal(ds, i, t, vz, az, w, st: RetrieveSettings, out: dict) -> list[str]:
    """Fill u_/v_ of the methods the file allows; returns their names."""
    methods = []
    u, v = _col(ds, "u")[i], _col(ds, "v")[i]
    if np.isfinite(u).any():
        out["u_aspen"], out["v_aspen"] = u, v
        methods.append("aspen")
    vx_all, vy_all = _col(ds, "vx"), _col(ds, "vy")
    if np.isfinite(vx_all[i]).sum() >= 8:
        t_all = np.asarray(ds["time"].values, float)
        for comp, vel_all in (("u", vx_all), ("v", vy_all)):
            _, acc_all = smooth_and_derivative(t_all, vel_all, st.period_s, st.max_gap_s)
            vel, acc = vel_all[i], acc_all[i]
            out[f"{comp}_raw"] = vel
            out[f"{comp}_find1"] = vel - acc * vz / st.g
            out[f"{comp}_find2"] = vel + acc * (np.where(np.isfinite(w), w, 0.0) - vz) / (
                fall.effective_gravity(st.g, np.where(np.isfinite(az), az, 0.0), st.g_eff_min))
        methods += ["raw", "find1", "find2"]
    return methods
