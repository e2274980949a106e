#!/usr/bin/env python
"""First look at the fall-speed residual of real dropsondes (HALO 2024, ASPEN QC files).

For every usable QC file: measured fall speed (-vz, ASPEN's ``dz``; and -d(gpsalt)/dt as a
check) against ASPEN's constant-CD point-model terminal speed

    V_t = sqrt(2 m g / (rho CD A)),   g = 9.8,   m, A, CD from the file's global attributes

(``dropjax.fall.terminal_speed``, g = ``dropjax.constants.G``), with rho dry (ASPEN,
p / (287.04 T)) and moist (Bolton e_s). Prints the mean ratio
measured/model in height bands and the RMS residual, per sonde type; checks that ASPEN's
``w_wind`` is dz + V_t and which density reproduces it; saves a figure (ratio and residual
against height, all sondes) to ``--out``.

    /tmp/dev/bin/python scripts/explore_real_falls.py --out /tmp

The 2020 files are held out for evaluation and are not read here.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dropjax.atmosphere import R_DRY_ASPEN, R_DRY_ASPEN_QC, rho_dry, rho_moist
from dropjax.constants import G  # ASPEN's g, 9.8 (reproduces its w_wind; 9.80665 does not)
from dropjax.fall import terminal_speed
from dropjax.io import read_batch, read_qc

DEFAULT_DATA = (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
                / "pydropsonde_example")
BANDS_KM = (0.0, 2.0, 5.0, 10.0, 14.5)


def gps_fall_speed(ds, half_window_s: float = 1.0):
    """-dz/dt from the GPS altitude (central difference over +-half_window_s)."""
    t, z = ds.time.values, ds.z.values
    ok = np.isfinite(z)
    out = np.full(t.shape, np.nan)
    tz, zz = t[ok], z[ok]
    out[ok] = -(np.interp(tz + half_window_s, tz, zz) - np.interp(tz - half_window_s, tz, zz)) / (
        2.0 * half_window_s)
    return out


def sonde_samples(ds, tmin_s: float):
    """Per-sample arrays of one sonde: height, measured (vz and GPS), model (dry, moist)."""
    a = ds.attrs
    m, area, cd = a["mass_kg"], a["chute_area_m2"], a["drag_coef"]
    t, p, T, vz = ds.time.values, ds.p.values, ds["T"].values, ds.vz.values
    z = np.where(np.isfinite(ds.z.values), ds.z.values, ds.z_geopotential.values)
    rh = np.where(np.isfinite(ds.rh.values), ds.rh.values, 0.0)  # no RH near the top: dry
    ok = np.isfinite(p) & np.isfinite(T) & np.isfinite(vz) & np.isfinite(z) & (t > tmin_s)
    if a.get("partial_fall", 0):
        ok &= t >= a["valid_from_time"]
    return {
        "z": z[ok],
        "meas": -vz[ok],
        "meas_gps": gps_fall_speed(ds)[ok],
        "dry": terminal_speed(m, rho_dry(p, T), area, cd, G)[ok],
        "moist": terminal_speed(m, rho_moist(p, T, rh), area, cd, G)[ok],
        "w_aspen": ds.w_aspen.values[ok],
        "drag_coef": cd,
    }


def band_table(samples: list[dict], model: str, meas: str = "meas"):
    """Rows (lo, hi, n, mean ratio, sd of per-sonde means, mean residual m/s, RMS m/s)."""
    rows = []
    for lo, hi in zip(BANDS_KM[:-1], BANDS_KM[1:]):
        ratios, resid, per = [], [], []
        for s in samples:
            b = (s["z"] >= lo * 1e3) & (s["z"] < hi * 1e3) & np.isfinite(s[meas])
            if b.sum() < 20:
                continue
            ratios.append(s[meas][b] / s[model][b])
            resid.append(s[meas][b] - s[model][b])
            per.append(np.mean(ratios[-1]))
        r, d = np.concatenate(ratios), np.concatenate(resid)
        rows.append((lo, hi, r.size, r.mean(), np.std(per), d.mean(), np.sqrt(np.mean(d**2)),
                     len(per)))
    return rows


def overall(samples, model, meas="meas"):
    m = np.concatenate([s[meas] for s in samples])
    v = np.concatenate([s[model] for s in samples])
    ok = np.isfinite(m)
    return np.mean(m[ok] / v[ok]), np.sqrt(np.mean((m[ok] - v[ok]) ** 2)), ok.sum()


def print_table(title, samples, model, meas="meas"):
    print(f"\n{title}")
    print("  band (km)   n      mean ratio  sd(sondes)  mean resid  RMS resid  sondes")
    for lo, hi, n, r, sd, d, rms, ns in band_table(samples, model, meas):
        print(f"  {lo:4.1f}-{hi:4.1f}  {n:6d}   {r:8.4f}    {sd:7.4f}    {d:+7.3f}    {rms:7.3f}"
              f"    {ns:3d}")
    r, rms, n = overall(samples, model, meas)
    print(f"  all        {n:6d}   {r:8.4f}                {'':7s}    {rms:7.3f}  (RMS m/s)")


def check_w_aspen(sondes):
    """max |w_wind - (dz + V_t(rho))| over all samples, for ASPEN's two gas constants."""
    out = {}
    for r_dry in (R_DRY_ASPEN, R_DRY_ASPEN_QC):
        worst, med = 0.0, []
        for ds in sondes:
            a = ds.attrs
            p, T, vz, w = ds.p.values, ds["T"].values, ds.vz.values, ds.w_aspen.values
            ok = np.isfinite(p) & np.isfinite(T) & np.isfinite(vz) & np.isfinite(w)
            vt = terminal_speed(a["mass_kg"], rho_dry(p[ok], T[ok], r_dry), a["chute_area_m2"],
                                a["drag_coef"], G)
            r = w[ok] - (vz[ok] + vt)
            worst = max(worst, float(np.max(np.abs(r))))
            med.append(np.median(r))
        out[r_dry] = (worst, float(np.median(med)))
    return out


def make_figure(groups: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 6), sharey=True)
    colors = {"RD41": "0.45", "mini": "tab:orange"}
    for typ, samples in groups.items():
        for k, s in enumerate(samples):
            lab = f"{typ} samples ({len(samples)} sondes)" if k == 0 else None
            axes[0].plot(s["meas"] / s["dry"], s["z"] / 1e3, ".", ms=1, alpha=0.25,
                         color=colors.get(typ, "k"), label=lab)
            axes[1].plot(s["meas"] - s["dry"], s["z"] / 1e3, ".", ms=1, alpha=0.25,
                         color=colors.get(typ, "k"))
        for model, ls in (("dry", "-"), ("moist", "--")):
            rows = band_table(samples, model)
            zz = np.repeat(BANDS_KM, 2)[1:-1]
            rr = np.repeat([r[3] for r in rows], 2)
            dd = np.repeat([r[5] for r in rows], 2)
            col = "k" if typ == "RD41" else "tab:red"
            axes[0].plot(rr, zz, ls, color=col, lw=2, label=f"{typ} band mean ({model} rho)")
            axes[1].plot(dd, zz, ls, color=col, lw=2)
    axes[0].axvline(1.0, color="b", lw=0.8)
    axes[1].axvline(0.0, color="b", lw=0.8)
    axes[0].set_xlim(0.8, 1.3)
    axes[1].set_xlim(-4.0, 5.0)
    axes[0].set_xlabel("measured / model fall speed  (-dz / V_t)")
    axes[1].set_xlabel("measured - model fall speed (m/s)")
    axes[0].set_ylabel("GPS altitude (km)")
    axes[0].legend(loc="upper left", fontsize=7, markerscale=8)
    fig.suptitle("HALO 2024 dropsondes (ASPEN QC): fall speed vs ASPEN's constant-CD point "
                 "model, V_t = sqrt(2 m g / (rho CD A))", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA,
                    help="pydropsonde_example folder (default: ../shared/data/real/...)")
    ap.add_argument("--out", type=Path, default=Path("/tmp"), help="folder for the figure")
    ap.add_argument("--tmin", type=float, default=30.0,
                    help="skip the first seconds after release (transient), default 30")
    ap.add_argument("--include-partial", action="store_true",
                    help="add the part below 2.8 km of the partial fall D20240921_154046")
    args = ap.parse_args(argv)

    res = read_batch(str(args.data / "HALO" / "2024*" / "Level_1" / "*QC.nc"), mixed="keep")
    print(res.summary())
    sondes = list(res.sondes)
    if args.include_partial:
        sondes.append(read_qc(args.data / "HALO/20240921/Level_1/D20240921_154046QC.nc",
                              allow_partial=True))
    groups: dict[str, list[dict]] = {}
    for ds in sondes:
        groups.setdefault(ds.attrs["sonde_type"], []).append(sonde_samples(ds, args.tmin))

    for typ, samples in groups.items():
        print(f"\n===== {typ}: {len(samples)} sondes, samples with t > {args.tmin:g} s =====")
        print_table("measured -vz (ASPEN dz) / model with DRY density (ASPEN)", samples, "dry")
        print_table("measured -vz / model with MOIST density", samples, "moist")
        print_table("check: measured -d(gpsalt)/dt / model (dry)", samples, "dry", "meas_gps")
        for lo, hi, n, r, *_ in band_table(samples, "dry"):
            print(f"  implied constant CD in {lo:g}-{hi:g} km: "
                  f"{samples[0]['drag_coef'] / r**2:.3f}  (CD_file / ratio^2)")
        w = np.concatenate([s["w_aspen"] for s in samples])
        print(f"  mean ASPEN w_wind over these samples: {np.nanmean(w):+.3f} m/s")

    print(f"\nASPEN w_wind = dz + V_t(rho_dry), g = {G:g}, m/A/CD from the file:")
    for r_dry, (worst, med) in check_w_aspen(sondes).items():
        print(f"  rho = p / ({r_dry:g} T): max |w_wind - (dz + V_t)| = {worst:.2e} m/s, "
              f"median {med:+.2e}")
    fig = args.out / "fall_speed_residual.png"
    make_figure(groups, fig)
    print(f"\nfigure: {fig}")


if __name__ == "__main__":
    main()
