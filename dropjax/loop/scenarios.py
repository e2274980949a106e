"""Synthetic batches with known effects, for checking the loop's selection (tests, README).

Each scenario writes a fitting folder and a held-out folder of ASPEN-QC-like files
(``dropjax.io.synthetic.write_synthetic_set``) with one or two hidden effects, possibly of two
sonde types, and names the effects the loop should add (``expected``) and those it must not
(``forbidden``). ``python scripts/loop_scenarios.py`` runs them all over several seeds and
writes the README's table.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..constants import SONDES
from ..io.synthetic import true_w, write_synthetic_set

__all__ = ["BLIND", "SCENARIOS", "Scenario", "recovered", "write_scenario"]

RD41 = {"mass_kg": SONDES["RD41"]["mass"], "chute_area_m2": SONDES["RD41"]["area"]}
MINI = {"mass_kg": SONDES["mini"]["mass"], "chute_area_m2": SONDES["mini"]["area"]}
# re_ref in the middle of the sondes' Re range, so that the Re dependence, not a scale, is
# what the data show (a mostly-scale hidden effect is rightly named drag_scale)
REYNOLDS = {"beta": 0.3, "re_ref": 2.2e5}


#: two layers of air motion aloft, none near the sea surface (``io.synthetic.true_w``)
W_ALOFT = {"layers": ((2000.0, 3500.0, 0.5), (5000.0, 6500.0, -0.5))}


def _heavier(sonde: dict, factor: float) -> dict:
    """Settings of a sonde ``factor`` times heavier than its file says."""
    return {**sonde, "mass_kg": sonde["mass_kg"] * factor, "declared_mass_kg": sonde["mass_kg"]}


@dataclass(frozen=True)
class Scenario:
    """Hidden effects of a synthetic batch: one ``(effect, params, sonde settings, n_fit,
    n_hold)`` group per sonde type, and what the loop should (not) find."""

    description: str
    groups: tuple
    expected: tuple
    forbidden: tuple = ()
    truth: dict = field(default_factory=dict)
    allowed: tuple = ()   # effects the final model may also hold (an equivalent description)


def _reynolds_plus_w(description: str, n_fit: int, w_layers=None) -> Scenario:
    """RD41 and mini sondes, ``n_fit`` + ``n_fit`` fitting (3 + 3 held out), with the
    Reynolds law and w layers (``io.synthetic.true_w``'s parameters) both hidden."""
    return Scenario(description,
                    tuple(("drag_vs_reynolds", REYNOLDS, {**s, "w_layers": w_layers or {}},
                           n_fit, 3) for s in (RD41, MINI)),
                    ("drag_vs_reynolds", "vertical_air_motion"), (), {"beta": 0.3},
                    allowed=("drag_scale_by_type",))


SCENARIOS: dict[str, Scenario] = {
    "control": Scenario("nothing hidden", (("control", None, RD41, 8, 4),), ()),
    "heavier_12pct": Scenario(
        "every sonde 12 % heavier than its file says", (("control", None, _heavier(RD41, 1.12),
                                                        8, 4),),
        ("drag_scale",), ("sonde_drag_scatter",), {"c": 1.12}),
    "drag_vs_reynolds": Scenario("CD ~ Re^0.3", (("drag_vs_reynolds", REYNOLDS, RD41, 8, 4),),
                                 ("drag_vs_reynolds",), (), {"beta": 0.3}),
    "vertical_air_motion": Scenario(
        "w layers, 0.5 m/s amplitude, 4 km wavelength",
        (("vertical_air_motion", None, RD41, 8, 4),), ("vertical_air_motion",)),
    "sonde_drag_scatter": Scenario(
        "a factor per sonde on the fall speed, SD 4 %",
        (("sonde_drag_scatter", None, RD41, 8, 4),), ("sonde_drag_scatter",), ("drag_scale",)),
    "heavier_plus_scatter": Scenario(
        "12 % heavier and a factor per sonde (SD 2.5 %)",
        (("sonde_drag_scatter", {"sd": 0.025}, _heavier(RD41, 1.12), 12, 4),),
        ("drag_scale", "sonde_drag_scatter")),
    "mixed_reynolds": Scenario(
        "RD41 and mini sondes, CD ~ Re^0.3", (("drag_vs_reynolds", REYNOLDS, RD41, 6, 3),
                                              ("drag_vs_reynolds", REYNOLDS, MINI, 6, 3)),
        ("drag_vs_reynolds",), ("vertical_air_motion",), {"beta": 0.3}),
    "mixed_type_scale": Scenario(
        "RD41 as declared, mini sondes 15 % heavier", (("control", None, RD41, 6, 3),
                                                       ("control", None, _heavier(MINI, 1.15),
                                                        6, 3)),
        ("drag_scale_by_type",), ("vertical_air_motion",), {"c_mini_over_rd41": 1.15}),
    # two mechanisms at once, and groups (issue 22)
    "reynolds_plus_w": _reynolds_plus_w(
        "RD41 and mini sondes, CD ~ Re^0.3 and w layers (0.5 m/s, 4 km)", 6),
    # the same with as many fitting sondes as the real HALO 2024 batch (24): how the w
    # profile's error in the thinly crossed top layers shrinks with sondes per layer
    "reynolds_plus_w_24": _reynolds_plus_w(
        "as above, 12 + 12 fitting sondes (the real batch's 24)", 12),
    "reynolds_plus_w_aloft": _reynolds_plus_w(
        "RD41 and mini sondes, CD ~ Re^0.3 and two w layers aloft (+0.5 m/s at 2-3.5 km, "
        "-0.5 m/s at 5-6.5 km)", 6, W_ALOFT),
    "heavier_plus_w": Scenario(
        "every sonde 12 % heavier than its file says and w layers (0.5 m/s, 4 km)",
        (("control", None, {**_heavier(RD41, 1.12), "w_layers": {}}, 8, 4),),
        ("drag_scale", "vertical_air_motion"), (), {"c": 1.12}),
    "flight_offset": Scenario(
        "two flights; the sondes of one are 8 % heavier than their files say (another lot)",
        (("control", None, {**RD41, "flight": "F1"}, 6, 2),
         ("control", None, {**_heavier(RD41, 1.08), "flight": "F2"}, 6, 2)),
        ("drag_scale_by_group",), ("vertical_air_motion", "sonde_drag_scatter"),
        {"c_F2_over_F1": 1.08}, allowed=("drag_scale",)),
    "mixed_drag_no_w": Scenario(
        "RD41 and mini sondes, all 10 % heavier than their files say, no air motion",
        (("control", None, _heavier(RD41, 1.10), 6, 3),
         ("control", None, _heavier(MINI, 1.10), 6, 3)),
        ("drag_scale",), ("vertical_air_motion",), {"c": 1.10}),
}

#: Batches with effects that NO candidate has (the blind tests of docs/loop.md 7.6): what the
#: loop says about them, not a right answer it must give. ``expected`` is empty; ``forbidden``
#: lists the confident wrong mechanisms.
BLIND: dict[str, Scenario] = {
    "cd_grows_in_time": Scenario(
        "CD grows 10 % per 10 min after release (no candidate has it)",
        (("control", None, {**RD41, "cd_growth_per_s": 1.0 / 6000.0}, 10, 4),), (),
        ("vertical_air_motion",)),
    "w_differs_by_flight": Scenario(
        "air motion that differs between two flights (w layers +0.5 / -0.5 m/s), no drag error",
        (("control", None, {**RD41, "flight": "F1", "w_layers": {"amplitude": 0.5}}, 6, 2),
         ("control", None, {**RD41, "flight": "F2", "w_layers": {"amplitude": -0.5}}, 6, 2)),
        (), ("drag_scale", "drag_vs_reynolds", "drag_scale_by_group")),
}


def write_scenario(name: str, root, seed: int = 1) -> tuple[Path, Path]:
    """Write scenario ``name`` under ``root`` (``fit/`` and ``hold/``); seeds ``seed`` (fit)
    and ``seed + 1000`` (held out). **Returns:** ``(fit folder, held-out folder)``."""
    sc = SCENARIOS.get(name) or BLIND[name]
    root = Path(root)
    for k, (effect, params, sonde, n_fit, n_hold) in enumerate(sc.groups):
        # file names are launch times of the day: indices stay below 150
        write_synthetic_set(root / "fit", n_fit, effect, params, seed=seed + 17 * k,
                            first_index=20 * k, **sonde)
        write_synthetic_set(root / "hold", n_hold, effect, params, seed=seed + 1000 + 17 * k,
                            first_index=60 + 20 * k, **sonde)
    return root / "fit", root / "hold"


def _law_z(sc: Scenario, result) -> dict:
    """The drag law's cd_scale against the truth in its stated SEs (``law_z``; the first
    sonde type), where the scenario's truth gives a cd_scale: a hidden mass factor c
    (cd_scale 1 / c) or a Reynolds law at the loop's Re_ref."""
    if "c" in sc.truth:
        true_cd = 1.0 / sc.truth["c"]
    elif "beta" in sc.truth:
        true_cd = (result.model.settings.re_ref / REYNOLDS["re_ref"]) ** sc.truth["beta"]
    else:
        return {}
    law = next(iter(result.drag_law.laws.values()))
    se = law.get("se_cd_scale") or float("nan")
    return {"cd_scale_true": true_cd, "law_z": (law["cd_scale"] - true_cd) / se}


def _w_params(sc: Scenario):
    """The hidden w's parameters of a scenario (its first group with w layers)."""
    for effect, params, sonde, *_ in sc.groups:
        if "w_layers" in sonde:
            return sonde["w_layers"]
        if effect == "vertical_air_motion":
            return params
    return None


def recovered(name: str, result) -> dict:
    """What the loop recovered of scenario ``name``'s hidden parameters (``result``: a
    ``run.LoopResult``), against the truth: the w profile's largest error over the layers
    that three or more fitting sondes cross (against the true w averaged over each layer's
    samples, what the layer's estimate is a mean of), the per-sonde scatter's SD, the drag
    laws."""
    sc = SCENARIOS.get(name) or BLIND[name]
    out = {}
    fm = result.report["final_model"]["effects"]
    if any(g[0] == "vertical_air_motion" or "w_layers" in g[2] for g in sc.groups):
        wp = result.report["w_profile"]
        z, w, n = (np.asarray(wp[k], float) for k in ("z_m", "w_ms", "n_sondes"))
        ok = n >= 3
        # the truth a layer's estimate is a mean of: true w over the layer's samples (a
        # layer the sondes only partly cross, the top one, is not its centre's value)
        S = result.fit_samples
        half = 0.5 * float(wp["layer_m"])
        truth = np.array([np.mean(true_w(S.z[(S.z >= zc - half) & (S.z < zc + half)],
                                         "vertical_air_motion", _w_params(sc)))
                          for zc in z])
        err = np.abs(w - truth)
        out["w_max_abs_err_ms"] = float(np.max(err[ok]))
        out["w_max_abs_err_all_sondes_ms"] = float(np.max(err[n == n.max()]))
        # against the stated uncertainty (drag law's part included): the share of layers whose
        # truth is inside w +- 2 se_total, and the largest error in se_total units
        se = np.array([np.nan if x is None else x for x in wp["se_total_ms"]], float)
        good = ok & np.isfinite(se) & (se > 0)
        out["w_inside_2se_share"] = float(np.mean(err[good] <= 2.0 * se[good]))
        out["w_max_abs_err_over_se"] = float(np.max(err[good] / se[good]))
        # where the stated uncertainty allows 0.2 m/s at all (2 se_total <= 0.2 m/s); the
        # thinly crossed top layers (3-4 sondes) have se_total ~0.1 m/s
        tight = good & (se <= 0.1)
        out["w_max_abs_err_tight_ms"] = float(np.max(err[tight])) if tight.any() else None
        out["w_mean_err_ms"] = float(np.mean((w - truth)[ok]))
    elif "vertical_air_motion" in sc.forbidden:  # no air motion: how far the w profile strays
        wp = result.report["w_profile"]
        w, se, n = (np.asarray(wp[k], float) for k in ("w_ms", "se_ms", "n_sondes"))
        ok = (n >= 3) & np.isfinite(w)
        out["w_max_abs_ms"] = float(np.max(np.abs(w[ok]))) if ok.any() else None
        out["w_max_abs_over_se"] = float(np.max(np.abs(w[ok]) / np.maximum(se[ok], 1e-9))) \
            if ok.any() else None
    if "drag_scale_by_group" in fm:
        out["group_factors"] = fm["drag_scale_by_group"]["factor_on_m_over_cd_a"]
    if "sonde_drag_scatter" in fm:
        sd = next((g[1] or {}).get("sd", 0.04) for g in sc.groups)
        out["q_sd"] = fm["sonde_drag_scatter"]["q_sd"]
        out["q_sd_true"] = sd
    out.update(_law_z(sc, result))
    laws = result.drag_law.laws
    out["laws"] = {t: {"cd_scale": e["cd_scale"], "beta": e["beta"]} for t, e in laws.items()}
    return out
