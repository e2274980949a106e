"""The sweep's aggregation as a Hydra callback and a command: `dropjax.sweep` is the library.

Runs automatically at the end of a `dropjax-simulate -m ...` multirun (`AggregateSweep`,
configured in `configs/simulate.yaml`), or by hand:

    python -m dropjax.apps.aggregate multirun/DATE/TIME
"""

from __future__ import annotations

import sys
from pathlib import Path

from dropjax.sweep import aggregate, comparison_markdown, inertia_label, sweep_figures

try:
    from hydra.experimental.callback import Callback
except ImportError:  # pragma: no cover
    Callback = object

__all__ = ["AggregateSweep", "aggregate", "comparison_markdown", "inertia_label",
           "sweep_figures"]


class AggregateSweep(Callback):
    """Hydra callback: aggregate the sweep when a multirun ends."""

    def on_multirun_end(self, config, **kwargs) -> None:
        try:
            out = aggregate(config.hydra.sweep.dir)
            print(f"dropjax: compared {len(out['runs'])} runs -> {config.hydra.sweep.dir}/comparison.md")
        except FileNotFoundError as err:
            print(f"dropjax: nothing to aggregate ({err})", file=sys.stderr)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -m dropjax.apps.aggregate SWEEP_DIR")
    res = aggregate(sys.argv[1])
    print((Path(sys.argv[1]) / "comparison.md").read_text())
