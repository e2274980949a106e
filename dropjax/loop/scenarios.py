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

__all__ = ["SCENARIOS", "Scenario", "recovered", "write_scenario"]

RD41 = {"mass_kg": SONDES["RD41"]["mass"], "chute_area_m2": SONDES["RD41"]["area"]}
MINI = {"mass_kg": SONDES["mini"]["mass"], "chute_area_m2": SONDES["mini"]["area"]}
# re_ref in the middle of the sondes' Re range, so that the Re dependence, not a scale, is
# what the data show (a mostly-scale hidden effect is rightly named drag_scale)
REYNOLDS = {"beta": 0.3, "re_ref": 2.2e5}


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
}


def write_scenario(name: str, root, seed: int = 1) -> tuple[Path, Path]:
    """Write scenario ``name`` under ``root`` (``fit/`` and ``hold/``); seeds ``seed`` (fit)
    and ``seed + 1000`` (held out). **Returns:** ``(fit folder, held-out folder)``."""
    sc = SCENARIOS[name]
    root = Path(root)
    for k, (effect, params, sonde, n_fit, n_hold) in enumerate(sc.groups):
        # file names are launch times of the day: indices stay below 150
        write_synthetic_set(root / "fit", n_fit, effect, params, seed=seed + 17 * k,
                            first_index=20 * k, **sonde)
        write_synthetic_set(root / "hold", n_hold, effect, params, seed=seed + 1000 + 17 * k,
                            first_index=60 + 20 * k, **sonde)
    return root / "fit", root / "hold"


def recovered(name: str, result) -> dict:
    """What the loop recovered of scenario ``name``'s hidden parameters (``result``: a
    ``run.LoopResult``), against the truth: the w profile's largest error over the layers
    that three or more fitting sondes cross, the per-sonde scatter's SD, the drag laws."""
    sc = SCENARIOS[name]
    out = {}
    fm = result.report["final_model"]["effects"]
    if any(g[0] == "vertical_air_motion" for g in sc.groups):
        wp = result.report["w_profile"]
        z, w, n = (np.asarray(wp[k], float) for k in ("z_m", "w_ms", "n_sondes"))
        ok = n >= 3
        out["w_max_abs_err_ms"] = float(np.max(np.abs(w[ok] - true_w(z[ok], "vertical_air_motion"))))
    if "sonde_drag_scatter" in fm:
        sd = next((g[1] or {}).get("sd", 0.04) for g in sc.groups)
        out["q_sd"] = fm["sonde_drag_scatter"]["q_sd"]
        out["q_sd_true"] = sd
    laws = result.drag_law.laws
    out["laws"] = {t: {"cd_scale": e["cd_scale"], "beta": e["beta"]} for t, e in laws.items()}
    return out
