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
- `w_sigma_<method>`: the total 1-sigma, and its parts `w_sigma_<part>_<method>` (`noise`,
  `law`, `scatter`, `density`; `uncertainty.py` says what each is and how it is correlated
  along the fall): the fall-speed noise estimated from this file's own record (or
  `vz_sigma_ms` when set) and its effect through z'' (the spline's noise gain); the drag law's
  parameter covariance (cd_scale, beta); ONE sonde's scatter about the law (`scatter_sd_log_cd`,
  a single number for the fall); the sensor's p and T bias through the density; all
  propagated with `jax.jacfwd` / `jax.jvp` of `fall.fall_speed`. `conventional` (ASPEN's
  constant CD) carries the noise, scatter and density parts; its law has no stated
  covariance (its error shows in the independent checks, `checks.py`).
- the fall speed z' (`fall_source`): `hydrostatic` (default; what ASPEN used: a QC file's
  `dz`, which follows the hydrostatic `alt`; other files: -(R T_v / g) d ln p / dt from the
  spline of ln p), `gps` (d gpsalt / dt from the spline of the GPS altitude) or `file` (the
  file's vz as it is: ASPEN's dz, the D file's GPS Doppler velocity).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import fall
from ..atmosphere import R_DRY_ASPEN_QC, rho_dry, rho_moist, sutherland_mu
from ..constants import G
from ..sounding import fall_model_settings, free_fall_mask, heights
from ..windfinding import find1, find2
from . import uncertainty as unc
from .derivatives import derivative_noise_gain, smooth_and_derivative

__all__ = ["RetrieveSettings", "W_METHODS", "U_METHODS", "FALL_SOURCES", "retrieve_sonde",
           "RetrievalError", "fall_velocity"]

W_METHODS = ("conventional", "eq19_no_accel", "eq19")
U_METHODS = ("aspen", "raw", "find1", "find2")
FALL_SOURCES = ("hydrostatic", "gps", "file")
#: File kinds whose own vz IS the hydrostatic fall speed: ASPEN's dz (it follows `alt`), and
#: the synthetic generator's (its written dz, the model's fall, plays ASPEN's).
HYDROSTATIC_VZ_KINDS = ("aspen_qc", "synthetic")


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
    vz_sigma_ms: float | None = None  # white noise of z' (1 sigma); None: estimated per file
    fall_source: str = "hydrostatic"  # z' from: hydrostatic | gps | file (FALL_SOURCES)
    p_sigma_pa: float = unc.P_SIGMA_PA  # the sensor's pressure bias (1 sigma)
    t_sigma_k: float = unc.T_SIGMA_K    # the sensor's temperature bias (1 sigma)
    spike_sigma: float = 6.0     # z' samples this many noise sigmas off its spline are spikes
    spike_floor_ms: float = 0.5  # ... and at least this far (m/s); spike_sigma = 0: keep all
    humidity: str = "dry"        # density of the drag law: dry (ASPEN's) or moist
    r_dry: float = R_DRY_ASPEN_QC
    g: float = G
    g_eff_min: float = 0.05      # g + z'' floored at this fraction of g


def _col(ds, name):
    if name in ds:
        return np.asarray(ds[name].values, float)
    return np.full(ds.sizes["time"], np.nan)


@jax.jit
def _v_and_grads(mass, rho, area, cd, mu, geff, theta, re_ref):
    """V, dV/d(cd_scale, beta), dV/d(g_eff), dV/d(log rho) (forward mode; one sample's
    function, vmapped)."""
    def v(th, g_, lrho, rho_, mu_):
        lw = fall.DragLaw(cd_scale=th[0], beta=th[1], re_ref=re_ref, reynolds=True)
        return fall.fall_speed(mass, jnp.exp(lrho), area, cd, mu_, lw, g=g_)

    def one(rho_, mu_, g_):
        lr = jnp.log(rho_)
        val, jt = jax.jvp(lambda th: v(th, g_, lr, rho_, mu_), (theta,),
                          (jnp.array([1.0, 0.0]),))
        _, jb = jax.jvp(lambda th: v(th, g_, lr, rho_, mu_), (theta,), (jnp.array([0.0, 1.0]),))
        _, dg = jax.jvp(lambda gg: v(theta, gg, lr, rho_, mu_), (g_,), (jnp.ones_like(g_),))
        _, dl = jax.jvp(lambda x: v(theta, g_, x, rho_, mu_), (lr,), (jnp.ones_like(lr),))
        return val, jnp.stack([jt, jb]), dg, dl

    return jax.vmap(one)(rho, mu, geff)


#: Records are padded to a multiple of this many samples before the jitted call, so that a
#: batch of sondes of different lengths compiles a handful of times, not once per sonde.
PAD = 1024


def _fall_speed_and_grad(mass, rho, area, cd, mu, geff, law: fall.DragLaw):
    """V, dV/d(cd_scale, beta) (n, 2), dV/d(g_eff) and dV/d(log rho) at every sample."""
    n = int(np.size(rho))
    n_pad = PAD * max(1, -(-n // PAD))
    pad = lambda x: np.pad(np.asarray(x, float), (0, n_pad - n), mode="edge")  # noqa: E731
    f = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    vals, jt, dg, dl = _v_and_grads(f(mass), f(pad(rho)), f(area), f(cd), f(pad(mu)),
                                    f(pad(geff)), f([float(law.cd_scale), float(law.beta)]),
                                    f(float(law.re_ref)))
    return (np.asarray(vals)[:n], np.asarray(jt)[:n], np.asarray(dg)[:n],
            np.asarray(dl)[:n])


def fall_velocity(ds, source: str, period_s: float, max_gap_s: float, r_dry: float,
                  g: float = G) -> np.ndarray:
    """z' (m/s, negative down) at every sample from `source` (`FALL_SOURCES`, module
    docstring). `hydrostatic` in a file without ASPEN's dz: -(R_dry T_v / g) d ln p / dt,
    T_v = p / (R_dry rho_moist) (ASPEN's alt is this integrated; its dz agrees to 1e-3 m/s
    on the shared QC files)."""
    t = np.asarray(ds["time"].values, float)
    if source == "file" or (source == "hydrostatic"
                            and str(ds.attrs.get("file_kind", "")) in HYDROSTATIC_VZ_KINDS):
        return _col(ds, "vz")
    if source == "gps":
        return smooth_and_derivative(t, _col(ds, "z"), period_s, max_gap_s)[1]
    p, T = _col(ds, "p"), _col(ds, "T")
    rh = np.clip(np.where(np.isfinite(_col(ds, "rh")), _col(ds, "rh"), 0.0), 0.0, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        lnp = np.where(p > 0, np.log(np.where(p > 0, p, 1.0)), np.nan)
        tv = p / (r_dry * rho_moist(p, T, rh))
    dlnp = smooth_and_derivative(t, lnp, period_s, max_gap_s)[1]
    return -r_dry * tv / g * dlnp


def retrieve_sonde(ds, law: fall.DragLaw, cov=None,
                   settings: RetrieveSettings = RetrieveSettings(),
                   scatter_sd_log_cd: float = 0.0) -> dict:
    """All retrievals of one sonde (see the module docstring). `law`: the drag law of its type
    (`fall.DragLaw.paper()` for ASPEN's); `cov`: 2 x 2 covariance of the law's (cd_scale, beta)
    or None; `scatter_sd_log_cd`: one sonde's SD about the law in log CD.

    **Returns:** dict of NumPy arrays over the usable samples (`t`, `z`, `p`, `T`, `rho`, `vz`,
    `az`, `w_<method>`, `w_sigma_<method>`, `w_sigma_<part>_<method>`, `u_<method>`,
    `v_<method>`, `w_aspen_file`, `dV_dlogcd_<method>`) and `info` (the sonde's settings,
    counts, methods present, noise estimate, fall source). Raises `RetrievalError` (no
    fall-model settings, too few samples, no fall speed from `fall_source`)."""
    st = settings
    a = ds.attrs
    src, m, area, cd = fall_model_settings(ds, RetrievalError)
    t = np.asarray(ds["time"].values, float)
    z, p, T = heights(ds), _col(ds, "p"), _col(ds, "T")
    vz = fall_velocity(ds, st.fall_source, st.period_s, st.max_gap_s, st.r_dry, st.g)
    rh = np.clip(np.where(np.isfinite(_col(ds, "rh")), _col(ds, "rh"), 0.0), 0.0, 1.0)
    if not np.isfinite(vz).any():
        raise RetrievalError(src, f"vz: no finite fall speed from fall_source={st.fall_source}"
                             + (" (the file has no pressure record)" if st.fall_source ==
                                "hydrostatic" else ""), "all_nan")
    ok = free_fall_mask(t, vz, a, st.skip_start_s, st.min_fall_speed,
                        usable=np.isfinite(z) & np.isfinite(p) & np.isfinite(T) & (p > 0) & (T > 0))
    if ok.sum() < st.min_samples:
        raise RetrievalError(src, f"{int(ok.sum())} usable samples (finite z, p, T, vz; "
                                  f"{st.skip_start_s:g} s after the first vz; falling faster "
                                  f"than {st.min_fall_speed:g} m/s) < {st.min_samples}",
                             "too_few_samples")
    vz, az_all, ok, noise = _noise_and_spikes(t, vz, ok, st)
    sig_vz = noise["vz_sigma_ms"]
    i = np.flatnonzero(ok)
    t, z, p, T, vz, rh, az = t[i], z[i], p[i], T[i], vz[i], rh[i], az_all[i]
    spacing = float(np.median(np.diff(t))) if t.size > 1 else 0.5
    if not np.isfinite(noise["vz_noise_corr_s"]):
        noise["vz_noise_corr_s"] = spacing
    rho_d = rho_dry(p, T, st.r_dry)
    rho = rho_d if st.humidity == "dry" else rho_moist(p, T, rh)
    sig_lrho = np.sqrt((st.p_sigma_pa / p) ** 2 + (st.t_sigma_k / T) ** 2)
    out = {"t": t, "z": z, "p": p, "T": T, "rh": rh, "rho": rho, "vz": vz, "az": az,
           "w_aspen_file": _col(ds, "w_aspen")[i]}
    for k in ("lat", "lon", "u", "v"):
        out[f"{k}_file"] = _col(ds, k)[i]
    out["z_geopotential"] = _col(ds, "z_geopotential")[i]
    out["z_gps"] = _col(ds, "z")[i]
    # conventional: ASPEN's own law and density
    v_conv = fall.terminal_speed(m, rho_d, area, cd, st.g)
    out["w_conventional"] = vz + v_conv
    out["dV_dlogcd_conventional"] = -0.5 * v_conv
    _parts(out, "conventional", np.full(t.shape, sig_vz), np.zeros(t.shape),
           0.5 * v_conv * scatter_sd_log_cd, 0.5 * v_conv * sig_lrho)
    sig_az = sig_vz * derivative_noise_gain(st.period_s, spacing)
    _eq19_winds(out, (m, rho, area, cd, sutherland_mu(T)), law, cov, sig_vz, sig_az, sig_lrho,
                scatter_sd_log_cd, st)
    methods_u = _horizontal(ds, i, t, vz, az, out["w_eq19"], st, out)
    info = {"source_file": src, "sonde_id": str(a.get("sonde_id", "")),
            "launch_time": str(a.get("launch_time", "")),
            "sonde_type": str(a.get("sonde_type", "")), "file_kind":
            str(a.get("file_kind", "")), "mass_kg": m, "chute_area_m2": area, "drag_coef": cd,
            "n_samples": int(t.size), "z_top_m": float(np.max(z)), "z_bottom_m": float(np.min(z)),
            "horizontal_methods": methods_u, "drag_law": law.as_dict(),
            "fall_source": st.fall_source, **noise,
            "spacing_s": spacing, "sigma_az_ms2": sig_az,
            "scatter_sd_log_cd": float(scatter_sd_log_cd),
            "density_sigma": {"p_pa": st.p_sigma_pa, "t_k": st.t_sigma_k}}
    out["info"] = info
    return out


def _noise_and_spikes(t, vz, ok, st: RetrieveSettings):
    """The fall speed's white noise (estimated about its spline, or the setting), with the GPS
    velocity spikes left out. **Returns:** `(vz, az, ok, noise)`: vz with spikes NaN, z'' from
    its spline, `ok` without the spikes, and the `info` entries `vz_sigma_ms`,
    `vz_sigma_source`, `vz_noise_corr_s` (NaN: the caller takes the sample spacing),
    `n_spikes_removed`."""
    vz_smooth, az_all = smooth_and_derivative(t, vz, st.period_s, st.max_gap_s)
    if st.vz_sigma_ms is None:
        sig_vz, corr_s = unc.estimate_noise(t, vz - vz_smooth, st.period_s, use=ok)
        noise_source = "estimated from this file's vz residual about its spline"
    else:
        sig_vz, corr_s, noise_source = float(st.vz_sigma_ms), float("nan"), "setting"
    n_spikes = 0
    if st.spike_sigma > 0 and np.isfinite(sig_vz):
        # GPS velocity spikes (raw D files): far outside the noise the record itself shows;
        # left out, and the spline (z'') fitted again without them
        spike = ok & (np.abs(vz - vz_smooth) > max(st.spike_sigma * sig_vz,
                                                   st.spike_floor_ms))
        n_spikes = int(spike.sum())
        if n_spikes:
            vz = np.where(spike, np.nan, vz)
            vz_smooth, az_all = smooth_and_derivative(t, vz, st.period_s, st.max_gap_s)
            ok = ok & ~spike
            if st.vz_sigma_ms is None:   # the spikes had pulled the spline off their neighbours
                sig_vz, corr_s = unc.estimate_noise(t, vz - vz_smooth, st.period_s, use=ok)
    return vz, az_all, ok, {"vz_sigma_ms": sig_vz, "vz_sigma_source": noise_source,
                            "vz_noise_corr_s": corr_s, "n_spikes_removed": n_spikes}


def _eq19_winds(out: dict, sonde, law, cov, sig_vz, sig_az, sig_lrho, scatter_sd_log_cd,
                st: RetrieveSettings) -> None:
    """`eq19_no_accel` and `eq19` (module docstring) with their sigma parts, into `out`;
    `sonde` is `(mass, rho, area, cd, mu)` at the samples."""
    m, rho, area, cd, mu = sonde
    vz, az, t = out["vz"], out["az"], out["t"]
    cov = np.zeros((2, 2)) if cov is None else np.asarray(cov, float)
    acc_ok = np.isfinite(az)
    geff = fall.effective_gravity(st.g, np.where(acc_ok, az, 0.0), st.g_eff_min)
    for name, g_used in (("eq19_no_accel", np.full(t.shape, st.g)), ("eq19", geff)):
        V, jt, dg, dlr = _fall_speed_and_grad(m, rho, area, cd, mu, g_used, law)
        w = vz + V
        if name == "eq19":
            w = np.where(acc_ok, w, np.nan)
        law_var = np.maximum(np.einsum("ni,ij,nj->n", jt, cov, jt), 0.0)
        noise = np.sqrt(sig_vz ** 2 + ((dg * sig_az) ** 2 if name == "eq19" else 0.0))
        dv_dlogcd = jt[:, 0] * float(law.cd_scale)   # dV / d log CD
        out[f"w_{name}"] = w
        out[f"dV_dlogcd_{name}"] = dv_dlogcd
        _parts(out, name, noise, np.sqrt(law_var), np.abs(dv_dlogcd) * scatter_sd_log_cd,
               np.abs(dlr) * sig_lrho)


def _parts(out: dict, name: str, noise, law, scatter, density) -> None:
    """Store the parts of w_sigma_<name> and their root sum of squares."""
    for k, v in zip(unc.PARTS, (noise, law, scatter, density)):
        out[f"w_sigma_{k}_{name}"] = np.asarray(v, float) * np.ones(out["t"].shape)
    out[f"w_sigma_{name}"] = np.sqrt(sum(out[f"w_sigma_{k}_{name}"] ** 2 for k in unc.PARTS))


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
            out[f"{comp}_find1"] = find1(vel, acc, vz, st.g)
            out[f"{comp}_find2"] = find2(vel, acc, vz, np.where(np.isfinite(az), az, 0.0), st.g,
                                         w=np.where(np.isfinite(w), w, 0.0),
                                         g_eff_min=st.g_eff_min)
        methods += ["raw", "find1", "find2"]
    return methods
