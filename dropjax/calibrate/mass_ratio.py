"""Effective m/(CD A) of a sonde from its measured fall rate and the air density.

A point object at terminal speed has V_t = sqrt(2 g K / rho), K = m / (CD A) (kg m^-2), so
the fall speeds are linear in sqrt(K): a closed-form least squares (`fit_mass_ratio`), per
sonde from a reader's Dataset (`mass_ratio_from_dataset`), combined per sonde type
(`mass_ratio_summary`). `synthetic_fall_profile` makes a measured-looking fall with a known K.
"""

from __future__ import annotations


import jax.numpy as jnp
import numpy as np

from .. import fall
from ..constants import SONDES, G
from .observations import CalibrationError, ObservationError


def fit_mass_ratio(vz, rho, g: float = G, mask=None, accel=None) -> dict:
    """Effective K = m / (CD A) (kg m^-2) of a sonde from its fall rate, by least squares.

    A point object at terminal speed has |vz| = V_t = sqrt(2 (g + az) K / rho), so with
    s_i = sqrt(2 (g + az_i) / rho_i) (`fall.terminal_speed_k` at K = 1) the fall speeds are
    linear in sqrt(K): the least squares estimate is sqrt(K) = sum s |vz| / sum s^2 (closed
    form, jax, differentiable in the data; `d/dK` of the misfit is zero there). Vertical
    air motion is the residual; it is correlated along a profile, so `K_std` inflates the
    independent-sample error `K_std_iid` by sqrt((1 + r1) / (1 - r1)), r1 the residuals'
    lag-1 autocorrelation (an AR(1) effective sample size).

    **Arguments:**
    - `vz`: sonde vertical velocity, m/s, negative down (n,); `rho`: air density kg m^-3 (n,).
    - `g`: m s^-2; `mask`: (n,) bool samples to use (default: all finite);
      `accel`: optional sonde vertical acceleration az (n,), m s^-2. The autocorrelation
      is taken between neighbouring array entries: pass successive measurements
      (`mass_ratio_from_dataset` drops the unusable ones first).

    **Returns:** dict of jax scalars `K`, `K_std`, `K_std_iid`, `residual_lag1_corr`,
    `rms_residual` (m/s), `n`.
    """
    vz = jnp.asarray(vz)
    rho = jnp.asarray(rho, vz.dtype)
    m = jnp.isfinite(vz) & jnp.isfinite(rho) & (rho > 0)
    if mask is not None:
        m = m & jnp.asarray(mask, bool)
    if accel is not None:
        a = jnp.asarray(accel, vz.dtype)
        m = m & jnp.isfinite(a)
        geff = g + jnp.where(m, a, 0.0)
    else:
        geff = g + 0.0 * vz
    m = m & (geff > 0)
    speed = jnp.where(m, -vz, 0.0)
    s = jnp.where(m, fall.terminal_speed_k(1.0, jnp.where(m, rho, 1.0), jnp.where(m, geff, 1.0)),
                  0.0)
    n = jnp.sum(m)
    sq = jnp.sum(s * speed) / jnp.sum(s * s)
    res = jnp.where(m, speed - s * sq, 0.0)
    var = jnp.sum(res * res) / jnp.maximum(n - 1, 1)
    sq_std = jnp.sqrt(var / jnp.sum(s * s))
    # vertical air motion is correlated along the fall: inflate by the AR(1) effective
    # sample size n_eff = n (1 - r1) / (1 + r1), r1 the lag-1 residual autocorrelation
    pair = m[1:] & m[:-1]
    r1 = jnp.sum(jnp.where(pair, res[1:] * res[:-1], 0.0)) / jnp.maximum(jnp.sum(res * res), 1e-30)
    r1 = jnp.clip(r1, 0.0, 0.999)
    inflate = jnp.sqrt((1.0 + r1) / (1.0 - r1))
    return dict(K=sq * sq, K_std=2.0 * sq * sq_std * inflate, K_std_iid=2.0 * sq * sq_std,
                residual_lag1_corr=r1, rms_residual=jnp.sqrt(var), n=n)


def synthetic_fall_profile(mass_kg: float = SONDES["RD41"]["mass"],
                           chute_area_m2: float = SONDES["RD41"]["area"],
                           drag_coef: float = SONDES["RD41"]["cd"],
                           true_drag_coef: float | None = None,
                           z_top: float = 10000.0, dt: float = 0.25, w_sigma: float = 0.5,
                           w_scale_s: float = 20.0, rh: float = 0.6, g: float = G,
                           seed: int = 0):
    """A synthetic measured fall in the readers' layout (an xarray Dataset): a point
    object at terminal speed through the ISA atmosphere (moist density), with
    correlated vertical air motion (std `w_sigma`, an AR(1) of time scale `w_scale_s`).

    The file's attributes carry the nominal setting (`mass_kg`, `chute_area_m2`,
    `drag_coef`); the fall uses `true_drag_coef` (default: the nominal), so the true
    K = mass / (true_drag_coef area) is known: `attrs['K_true']`.
    """
    import xarray as xr

    from .. import atmosphere

    cd_true = drag_coef if true_drag_coef is None else true_drag_coef
    k_true = fall.mass_ratio(mass_kg, cd_true, chute_area_m2)
    from ..io.synthetic import ar1_series, euler_fall

    rng = np.random.default_rng(seed)
    zg = np.linspace(0.0, z_top, int(z_top / 5.0) + 2)   # density looked up on a 5 m grid
    pg, tg = atmosphere.standard_atmosphere(zg)
    vt_g = fall.terminal_speed_k(k_true, atmosphere.rho_moist(pg, tg, rh), g)
    n_max = int(4 * z_top / 8 / dt) + 10
    w = ar1_series(rng, n_max, w_sigma, w_scale_s, dt, start=0.0)
    z, _ = euler_fall(z_top, dt, lambda zz, i: w[i] - float(np.interp(zz, zg, vt_g)), n_max)
    w = w[:z.size]
    p, T = atmosphere.standard_atmosphere(z)
    vz = w - fall.terminal_speed_k(k_true, atmosphere.rho_moist(p, T, rh), g)
    t = np.arange(z.size) * dt
    ds = xr.Dataset({"z": ("time", z, {"units": "m"}), "p": ("time", p, {"units": "Pa"}),
                     "T": ("time", T, {"units": "K"}),
                     "rh": ("time", np.full(z.size, rh), {"units": "1"}),
                     "vz": ("time", vz, {"units": "m s-1"})},
                    coords={"time": ("time", t, {"units": "s"})})
    ds.attrs = dict(mass_kg=mass_kg, chute_area_m2=chute_area_m2, drag_coef=drag_coef,
                    K_true=k_true, true_drag_coef=cd_true, sonde_id="synthetic")
    return ds


def _check_profile_units(ds):
    med = lambda v: float(np.nanmedian(np.asarray(ds[v].values, float)))  # noqa: E731
    for v in ("vz", "p", "T"):
        if v not in ds.variables:
            raise ObservationError(f"sonde dataset: variable {v!r} missing (need vz m/s, p Pa, "
                                   "T K)")
        if not np.isfinite(np.asarray(ds[v].values, float)).any():
            raise ObservationError(f"sonde dataset: {v} has no finite value")
    p, T, vz = med("p"), med("T"), med("vz")
    if not 5.0e3 <= p <= 1.2e5:
        hint = " (looks like hPa)" if 50 <= p <= 1200 else ""
        raise ObservationError(f"sonde dataset: median p = {p:.4g}: pressure must be in Pa{hint}")
    if not 150.0 <= T <= 350.0:
        hint = " (looks like degC)" if -100 <= T <= 60 else ""
        raise ObservationError(f"sonde dataset: median T = {T:.4g}: temperature must be in K{hint}")
    if not -100.0 < vz < -1.0:
        raise ObservationError(f"sonde dataset: median vz = {vz:.4g}: a falling sonde has vz "
                               "between -100 and -1 m/s (negative down; check units and sign)")
    if "rh" in ds.variables and np.isfinite(np.asarray(ds["rh"].values, float)).any():
        rh = float(np.nanmax(np.asarray(ds["rh"].values, float)))
        if rh > 1.5:
            raise ObservationError(f"sonde dataset: max rh = {rh:.4g}: relative humidity must be a "
                                   "fraction 0-1 (looks like percent)")


def mass_ratio_from_dataset(ds, density: str = "moist", skip_s: float = 10.0,
                            min_speed: float = 2.0, g: float = G,
                            use_accel: bool = False) -> dict:
    """Fitted and nominal m/(CD A) of a measured sonde (a per-sonde xarray Dataset in
    the readers' layout: `vz` m/s negative down, `p` Pa, `T` K, `rh` 0-1, attrs
    `mass_kg`, `chute_area_m2`, `drag_coef`; time in s since release).

    **Arguments:**
    - `density`: 'moist' (p, T, rh) or 'dry' (ASPEN's p / (R_d T)).
    - `skip_s`: leave out the first seconds after release (parachute opening, not yet
      at terminal speed); `min_speed`: leave out samples falling slower (the splash).
    - `use_accel`: include the sonde's vertical acceleration d vz / dt (noisy in
      measured data, so off by default).

    **Returns:** dict: `K_fit`, `K_std`, `K_nominal` (= mass / (drag_coef area)),
    `ratio` (fit / nominal), `cd_effective` (= mass / (K_fit area), the CD that gives
    the measured fall with the nominal mass and area), `rms_residual` m/s, `n`, and the
    settings used.
    """
    from .. import atmosphere

    _check_profile_units(ds)
    if density not in ("moist", "dry"):
        raise CalibrationError(f"density = {density!r}: choose 'moist' or 'dry'")
    vz = np.asarray(ds["vz"].values, float)
    p = np.asarray(ds["p"].values, float)
    T = np.asarray(ds["T"].values, float)
    if density == "moist" and "rh" in ds.variables:
        rh = np.asarray(ds["rh"].values, float)
        rh = np.where(np.isfinite(rh), rh, 0.0)
        rho = atmosphere.rho_moist(p, T, np.clip(rh, 0.0, 1.0))
    else:
        rho = atmosphere.rho_dry(p, T)
    t = np.asarray(ds["time"].values, float)
    mask = (t >= skip_s) & (vz < -min_speed)
    accel = None
    if use_accel:
        ok = np.isfinite(vz)
        accel = np.full_like(vz, np.nan)
        if ok.sum() > 2:
            accel[ok] = np.gradient(vz[ok], t[ok])
    # keep only the usable samples, in order: the residuals' lag-1 autocorrelation is then
    # taken between successive measurements (QC files interleave missing samples)
    keep = mask & np.isfinite(vz) & np.isfinite(rho)
    if accel is not None:
        keep &= np.isfinite(accel)
        accel = accel[keep]
    if keep.sum() < 10:
        raise ObservationError(f"sonde dataset: only {int(keep.sum())} usable samples (finite vz, "
                               f"p, T after skip_s = {skip_s} s, falling faster than {min_speed} "
                               "m/s); need >= 10")
    r = fit_mass_ratio(vz[keep], rho[keep], g=g, accel=accel)
    a = ds.attrs
    mass, area, cd = (float(a.get(k, np.nan)) for k in ("mass_kg", "chute_area_m2", "drag_coef"))
    k_nom = fall.mass_ratio(mass, cd, area) if cd > 0 and area > 0 else float("nan")
    k_fit = float(r["K"])
    return dict(K_fit=k_fit, K_std=float(r["K_std"]), K_std_iid=float(r["K_std_iid"]),
                residual_lag1_corr=float(r["residual_lag1_corr"]), K_nominal=k_nom,
                ratio=k_fit / k_nom,
                cd_effective=mass / (k_fit * area) if area > 0 else float("nan"),
                rms_residual=float(r["rms_residual"]), n=int(r["n"]), density=density,
                skip_s=skip_s, mass_kg=mass, chute_area_m2=area, drag_coef=cd,
                sonde_id=str(a.get("sonde_id", "")))


def sonde_type(r: dict) -> str:
    """The sonde type of a `mass_ratio_from_dataset` row: its nominal mass, area and CD."""
    return f"m={r['mass_kg']:g} kg, A={r['chute_area_m2']:g} m2, CD={r['drag_coef']:g}"


def mass_ratio_summary(rows: list[dict], log=None) -> dict:
    """Per sonde type, the mean K of its sondes and its standard error from their scatter.

    **Arguments:** `rows`: `mass_ratio_from_dataset` dicts (with `K_true` / `rel_err` for
    synthetic falls); `log`: optional progress callback.

    **Returns:** {sonde type: dict `n`, `K_mean`, `K_sem`, `K_nominal`, `ratio_mean`,
    `ratio_std`, `cd_effective_mean` (and `K_true`, `rel_err` when all rows know the truth)}.
    """
    combined = {}
    for typ in sorted({sonde_type(r) for r in rows}):
        rr = [r for r in rows if sonde_type(r) == typ]
        k = np.array([r["K_fit"] for r in rr])
        ratio = np.array([r["ratio"] for r in rr])
        comb = dict(n=len(rr), K_mean=float(k.mean()),
                    K_sem=float(k.std(ddof=1) / np.sqrt(k.size)) if k.size > 1 else rr[0]["K_std"],
                    K_nominal=rr[0]["K_nominal"], ratio_mean=float(ratio.mean()),
                    ratio_std=float(ratio.std(ddof=1)) if k.size > 1 else None,
                    cd_effective_mean=float(np.mean([r["cd_effective"] for r in rr])))
        if all("K_true" in r for r in rr):
            comb["K_true"] = rr[0]["K_true"]
            comb["rel_err"] = comb["K_mean"] / comb["K_true"] - 1.0
        combined[typ] = comb
        if log:
            log("%s: %d sondes, K = %.4f +- %.4f kg m-2 (nominal %.4f, ratio %.4f)", typ,
                comb["n"], comb["K_mean"], comb["K_sem"], comb["K_nominal"], comb["ratio_mean"])
    return combined


def mass_ratio_rows(sondes, log=None, **settings) -> tuple[list[dict], list[dict]]:
    """`mass_ratio_from_dataset` of each `(name, dataset)` in `sondes` (with `K_true` and
    `rel_err` when the dataset knows its truth, as `synthetic_fall_profile`'s do).

    **Returns:** `(rows, rejected)`: the fitted rows (each with its `file` name) and
    `{file, reason}` of the sondes that gave no fit.
    """
    rows, rejected = [], []
    for name, ds in sondes:
        try:
            r = mass_ratio_from_dataset(ds, **settings)
        except CalibrationError as err:
            rejected.append(dict(file=name, reason=str(err)))
            if log:
                log("rejected %s: %s", name, err)
            continue
        r["file"] = name
        if "K_true" in ds.attrs:
            r["K_true"] = float(ds.attrs["K_true"])
            r["rel_err"] = r["K_fit"] / r["K_true"] - 1.0
        rows.append(r)
        if log:
            log("%s: K_fit %.4f +- %.4f kg m-2, nominal %.4f (ratio %.4f, effective CD %.4f)",
                name.rsplit("/", 1)[-1], r["K_fit"], r["K_std"], r["K_nominal"], r["ratio"],
                r["cd_effective"])
    return rows, rejected


def mass_ratio_report(rows: list[dict], rejected: list[dict], settings: dict, log=None) -> dict:
    """The summary of target=mass_ratio (`calibration.json`): per sonde K, its truth and
    error when known, the per-type combination (`mass_ratio_summary`), the rejected files.

    **Returns:** dict; `final_loss` is the mean squared fall-speed residual / 2 (m2 s-2).
    """
    kf = np.array([r["K_fit"] for r in rows])
    one = len(rows) == 1
    trues, errs = [r.get("K_true") for r in rows], [r.get("rel_err") for r in rows]
    return dict(target="mass_ratio", status="converged", message="closed-form least squares",
                fitted=float(kf[0]) if one else kf.tolist(),
                true=trues[0] if one else trues, rel_err=errs[0] if one else errs,
                iterations=1,
                final_loss=float(np.mean([r["rms_residual"] ** 2 for r in rows]) / 2),
                nominal=[r["K_nominal"] for r in rows],
                combined=mass_ratio_summary(rows, log=log), sondes=rows,
                rejected=rejected, settings=settings,
                note="K = m / (CD A) in kg m-2; per sonde type, combined = the mean of the "
                     "sondes and its standard error from their scatter; final_loss = mean "
                     "squared fall-speed residual / 2 (m2 s-2)")
