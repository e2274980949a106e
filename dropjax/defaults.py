"""The simulation's defaults: written once, in the YAML of `configs/`, and read here.

`simconfig.build_simulation` takes any mapping (the app's composed config, or a library
user's or a test's partial dict). A setting the mapping leaves out takes the value that
`dropjax-simulate` would compose: the option `configs/simulate.yaml`'s defaults list picks
for its group (`ensemble/small.yaml`, `sonde/paper.yaml`, ...), the root's own keys for
`integrator` and `release`. The air's and the wind's numbers come from the option of the
kind the mapping asks for (`air/<kind>.yaml`, `wind/<kind>.yaml`), the wind's kind by default
`loglaw`: the YAML's `field` needs a generated field, which only the app makes.

Read with OmegaConf, outside Hydra (so also inside a Hydra run), once per process; the
interpolations of the files (`model.cd: ${oc.select:sonde.cd,0.61}`) are resolved against
the defaults themselves.
"""
from __future__ import annotations

import functools
from importlib import resources

__all__ = ["ROOT", "default", "defaults"]

#: The app whose YAML holds the simulation's defaults.
ROOT = "simulate"
#: Groups whose option is the mapping's `<group>.kind` (an option file of that name).
_BY_KIND = {"air": "constant", "wind": "loglaw"}
#: Groups of the root's defaults list that are not the simulation's settings.
_NOT_SIM = ("field", "retrieval", "vertical", "experiment", "_self_")


def _load(rel: str):
    from omegaconf import OmegaConf

    path = resources.files("dropjax.configs").joinpath(rel)
    return OmegaConf.create(path.read_text()) if path.is_file() else None


@functools.cache
def defaults(air_kind: str = "constant", wind_kind: str = "loglaw") -> dict:
    """Every default of the simulation as a plain nested dict, for the given air and wind
    kinds (their option files; a kind without a file, e.g. `gusts`, adds no numbers)."""
    from omegaconf import OmegaConf

    root = _load(f"{ROOT}.yaml")
    tree = {k: v for k, v in OmegaConf.to_container(root).items() if k not in ("defaults",
                                                                               "hydra")}
    for item in OmegaConf.to_container(root).get("defaults", []):
        if not isinstance(item, dict):
            continue
        (group, option), = item.items()
        if group in _NOT_SIM or option is None:
            continue
        option = {"air": air_kind, "wind": wind_kind}.get(group, option)
        node = _load(f"{group}/{option}.yaml")
        if node is not None:
            tree[group] = OmegaConf.to_container(node)
    return OmegaConf.to_container(OmegaConf.create(tree), resolve=True)


def default(cfg: dict, dotted: str):
    """The default of the setting `dotted` ('ensemble.n_drops') for the mapping `cfg` (its
    air and wind kinds pick those groups' options), or None where the YAML has none."""
    from .validate import lookup

    kinds = [str(lookup(cfg, f"{g}.kind", d)) for g, d in _BY_KIND.items()]
    return lookup(defaults(*kinds), dotted)
