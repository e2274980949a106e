"""Effects that choose the air density of the drag law: ``air_density`` and ``humidity``.

Both switch the model's density source (``model.density``: ``dry`` = p / (R_d T) from the
data, ``moist`` = Bolton's moist density from p, T, RH; ``isa`` / ``constant`` are baseline
variants); neither has parameters.
"""
from __future__ import annotations

from typing import final

from .base import Effect

__all__ = ["AirDensity", "Humidity"]

DATA_DENSITIES = ("dry", "moist")  # the density sources computed from the data


@final
class AirDensity(Effect):
    """The data's dry density instead of the ISA's or a constant. In a data-density baseline it
    is not a candidate; its ablations (the model's density replaced by the ISA's and by the
    constant, refitted) are reported instead."""

    name = "air_density"
    role = "density"
    description = "density from the data (p, T) instead of a constant or the ISA"
    has_ablation = True
    ablation_label_key = "density"
    ablation_gain_key = "score_gain_of_data_density"

    def why_not(self, model) -> str:
        if model.density in DATA_DENSITIES:
            return (f"in the baseline: the model already uses the data's density "
                    f"({model.density}); see the ablation in the report")
        return ""

    def add_to(self, model) -> None:
        model.density = "dry"

    def ablations(self, model) -> dict:
        if model.density not in DATA_DENSITIES:
            return {}

        def with_density(alt):
            def edit(m):
                m.density = alt
            return edit

        return {alt: with_density(alt) for alt in ("isa", "constant")}

    def params_report(self, model) -> dict:
        return {"density": "dry (p, T from the data)"}


@final
class Humidity(Effect):
    """Moist density (Bolton's e_s, RH from the file) instead of the dry one; needs the data's
    density."""

    name = "humidity"
    role = "density"
    description = "moist density (Bolton e_s, RH from the file) instead of dry"

    def why_not(self, model) -> str:
        if model.density == "moist":
            return "in the baseline (moist density)"
        if model.density != "dry":
            return (f"needs the data's density (model density: {model.density}); "
                    "add air_density first")
        return ""

    def add_to(self, model) -> None:
        model.density = "moist"

    def params_report(self, model) -> dict:
        return {"density": "moist (p, T, RH from the data)"}
