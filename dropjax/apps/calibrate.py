"""`dropjax-calibrate`: fit the drag coefficient to (pseudo-)observations; sensitivities.

Examples:
    dropjax-calibrate                                   # target=scalar: point-model CD
    dropjax-calibrate target=table                      # CD(alpha) table of the alternative model
    dropjax-calibrate target=mass_ratio data=files data.path='/data/*QC.nc'
    dropjax-calibrate target=drag_law data=files data.path=DIR   # through the replay
    dropjax-calibrate target=sensitivity                # d(profile)/d(inertia), d/d(CD knots)
    dropjax-calibrate optimizer=adam target.start=0.8

A thin Hydra app: compose (`configs/calibrate.yaml`; its groups target, data and optimizer
are found through `hydra.searchpath` there), call the library (`dropjax.calibrate`,
`dropjax.replay`), write into the Hydra run directory, return the final loss. Writes
`calibration.json` (target, status, fitted, true, rel_err, iterations, final_loss, ...),
`loss_curve.csv` and figures (`loss_curve.png`, `table_fit.png` for the table;
`sensitivity.json` and `sensitivity.png` for target=sensitivity). Exit status: 0 fitted,
2 bad configuration or input, 3 the optimisation diverged (calibration.json then says
`"status": "diverged"` and holds the last finite iterate).
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from dropjax.apps.shell import (
    EXIT_BAD_INPUT,
    console,
    entry,
    output_dir,
    quiet_jax,
    run_app,
    use_precision,
)

log = logging.getLogger("dropjax.calibrate")

#: Exit status of a fit that diverged (calibration.json says so and holds the last iterate)
EXIT_DIVERGED = 3


def run(cfg, out_dir: Path) -> dict:
    """Run the configured task and write its outputs into `out_dir`.

    **Returns:** the summary written to the JSON file. Raises `ConfigError` /
    `CalibrationError` (bad input) or `Diverged` (after writing the JSON).
    """
    from dropjax.simconfig import check_writable

    quiet_jax()

    c = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)
    out_dir = Path(out_dir)
    names = [v for v in (c.get("output") or {}).values() if isinstance(v, str)]
    names += ["calibration.json"] * ("json" not in c.get("output", {}))
    check_writable(out_dir, names, claim=True)
    use_precision(c["sim"].get("integrator", {}).get("precision", "float64"))
    from dropjax.calibrate import tasks

    run_task = {"mass_ratio": tasks.run_mass_ratio, "drag_law": tasks.run_drag_law,
                "sensitivity": tasks.run_sensitivity}.get(c["target"].get("kind"), tasks.run_fit)
    return run_task(c, out_dir)


def check_settings(cfg) -> None:
    """Every setting checked, nothing fitted or written: the check `validate.ValidateFirst`
    runs before Hydra creates the run folder (`ConfigError` / `CalibrationError` naming each
    bad setting). The observations themselves (a file's contents) are checked by the run."""
    from dropjax.calibrate import experiment, tasks

    c = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)
    use_precision((c.get("sim") or {}).get("integrator", {}).get("precision", "float64"))
    kind = (c.get("target") or {}).get("kind")
    if kind == "mass_ratio":
        tasks.mass_ratio_settings(c)
    elif kind == "drag_law":
        tasks.drag_law_settings(c)
    elif kind == "sensitivity":
        experiment.check_sim(c["sim"])
    else:
        experiment.check_fit(c)


@hydra.main(version_base="1.3", config_path="pkg://dropjax.configs", config_name="calibrate")
def _main(cfg: DictConfig) -> float | None:
    """Run, and exit 2 on bad input, 3 on divergence."""
    from dropjax.calibrate import CalibrationError
    from dropjax.calibrate.tasks import Diverged

    out_dir = output_dir()
    # ValueError: ConfigError and ObservationError too (bad input); Diverged: the JSON is written
    summary = run_app("dropjax-calibrate", lambda: run(cfg, out_dir), out_dir,
                      {Diverged: EXIT_DIVERGED, CalibrationError: EXIT_BAD_INPUT,
                       ValueError: EXIT_BAD_INPUT})
    return summary.get("final_loss")


def main() -> None:
    """Console-script entry point."""
    entry("dropjax-calibrate", _main)


script = console(main)   # the console script: main(), then the process ends at once


if __name__ == "__main__":
    main()
