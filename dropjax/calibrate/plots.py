"""Figures of a calibration: the loss curve, the fitted CD table, the inertia sensitivity.

Each function takes NumPy values (never traced ones), writes one PNG atomically
(`output.atomic_write`) and returns its path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..output import atomic_write


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> Path:
    import matplotlib.pyplot as plt

    out = atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return out


def loss_curve_figure(path, history, final_loss: float, title: str) -> Path:
    """Loss minus the final loss per iteration (log scale), titled `title`."""
    plt = _pyplot()
    h = np.asarray(history, float)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ok = np.isfinite(h)
    if ok.any():
        ref = min(h[ok].min(), final_loss) if np.isfinite(final_loss) else h[ok].min()
        ax.semilogy(np.flatnonzero(ok), h[ok] - ref + 1e-12, "o-", ms=3)
    else:  # diverged from the start: nothing finite to draw
        ax.text(0.5, 0.5, "no finite loss", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss - final loss (per sample)")
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def table_figure(path, table, fitted, start, true, diag: dict, std, interp) -> Path:
    """The fitted CD(alpha) against the truth and the start, knots +-2 posterior std, the
    constrained range; below, the visit fraction and the resolution per knot (`diag` from
    `identifiability.table_diagnostics`)."""
    import jax.numpy as jnp

    from .identifiability import spline_basis

    plt = _pyplot()
    knots = np.asarray(diag["knots_deg"])
    a = np.linspace(knots[0], knots[-1], 301)
    w = spline_basis(table, jnp.asarray(np.radians(a), table.alpha.dtype), interp)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(6.5, 6), sharex=True,
                                  gridspec_kw={"height_ratios": [2.2, 1]})
    if true is not None:
        ax.plot(a, w @ true, "k-", lw=1.5, label="true")
    ax.plot(a, w @ start, "C7--", lw=1, label="start")
    ax.plot(a, w @ fitted, "C3-", lw=1.2, label="fitted")
    ax.errorbar(knots, fitted, yerr=2 * np.asarray(std), fmt="o", color="C3", ms=3, capsize=2,
                label="fitted knots +-2 posterior std")
    con = np.asarray(diag["resolution"]) >= diag["resolution_threshold"]
    if con.any():
        ax.axvspan(knots[con].min() - 2.5, knots[con].max() + 2.5, color="C2", alpha=0.12,
                   label="constrained knots")
    ax.set_ylabel("whole-system CD")
    ax.set_ylim(0.3, 1.0)
    ttl = "CD(alpha) calibration"
    if diag.get("rms_visited") is not None:
        ttl += f": RMS over visited angles {diag['rms_visited']:.4f}"
    ax.set_title(ttl, fontsize=10)
    ax.legend(fontsize=7, loc="upper center")
    vis = np.asarray(diag["visit_fraction"])
    ax2.bar(knots, vis, width=4, color="C0", alpha=0.6, label="visit fraction")
    ax2.set_yscale("log")
    ax2.set_ylim(1e-4, 1)
    ax2.set_ylabel("visits (fraction)")
    ax3 = ax2.twinx()
    ax3.plot(knots, np.clip(diag["resolution"], 0, 1), "C1o-", ms=3, label="resolution diag(R)")
    ax3.set_ylim(0, 1.05)
    ax3.set_ylabel("data share diag(R)")
    ax2.set_xlabel("angle of attack (deg)")
    fig.tight_layout()
    return _save(fig, path)


def sensitivity_figure(path, zg, comp, fds, dI, cases, ref, inertia, quantity) -> Path:
    """Per inertia case, the finite difference of drop 0's profile against the autodiff
    prediction dq/dI x dI (`comp`, `fds`, `dI` from `sensitivity.inertia_comparison`;
    `inertia(case) -> kg m^2`)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(cases), figsize=(3.6 * len(cases), 4.5), sharey=True,
                             squeeze=False)
    i_ref = inertia(ref)
    for ax, case in zip(axes[0], cases, strict=True):
        di = inertia(case) - i_ref
        ax.plot(fds[case][0], zg, "k-", lw=2.5, alpha=0.4, label="finite difference (runs)")
        ax.plot(dI[0] * di, zg, "C3-", lw=1.0, label="autodiff dq/dI x dI")
        row = comp[case]
        ax.set_title(f"{case} - {ref}: max |FD| {row['max_abs_fd']:.3f},\n"
                     f"max |AD - FD| {row['max_abs_diff']:.1e} m/s", fontsize=8)
        ax.set_xlabel(f"difference in {quantity} (m/s), drop 0")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("height (m)")
    fig.tight_layout()
    return _save(fig, path)
