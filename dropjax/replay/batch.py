"""A batch of measured sondes, ready to fly in one jitted, vmapped call.

`build_batch(datasets)` turns reader datasets into a `ReplayBatch`: for every sonde its
measured free fall (`sounding.measured_fall`), its air and wind resampled onto regular height
grids padded to ONE length (so all sondes stack), its release (first usable height, measured
vz), the height it must reach (its last usable sample) and its sonde settings (m, A, CD from the
file). `fly(batch, law)` integrates them all with `integrate.simulate_batch`. Sondes that cannot
be flown are listed in `rejected` with their reasons; they never stop the batch.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from .. import aero as aero_mod
from .. import constants as C
from .. import fall as fall_mod
from .. import integrate, models
from ..sounding import FallSettings, MeasuredFall, SoundingError, measured_fall, profile_air
from ..sounding import profile_wind

__all__ = ["ReplayBatch", "build_batch", "fly", "stack", "laws_for"]


def _stack_leaf(*xs):
    if all(isinstance(x, jax.Array) and not x.weak_type for x in xs):
        # one host copy and one transfer, not a device op per sonde: the same values and dtype
        return jnp.asarray(np.stack([np.asarray(x) for x in xs]), dtype=xs[0].dtype)
    return jnp.stack([jnp.asarray(x) for x in xs])


def stack(trees):
    """Stack a list of identically shaped pytrees along a new leading axis."""
    return jax.tree_util.tree_map(_stack_leaf, *trees)


@dataclasses.dataclass
class ReplayBatch:
    """Stacked inputs of `integrate.simulate_batch` (leading axis: sonde) and the measured
    falls they are compared with. `params.drag` is a placeholder law: `fly` replaces it."""

    falls: list[MeasuredFall]
    model: object
    params: models.SondeParams
    wind: object
    release: integrate.Release
    z_ground: jax.Array
    t_release: jax.Array
    dt: jax.Array
    n_inner: int
    n_save: int
    interp: str
    rejected: list[tuple[str, str, str]]
    settings: FallSettings

    @property
    def n(self) -> int:
        return len(self.falls)

    @property
    def types(self) -> list[str]:
        return [f.sonde_type for f in self.falls]


def laws_for(falls, law, dtype=None, reynolds: bool | None = None) -> fall_mod.DragLaw:
    """One stacked `DragLaw` (leading axis: sonde) from `law`: a `DragLaw` (the same for
    every sonde), a `DragLawFile` (each sonde's own type), or None (the file's constant CD)."""
    if law is None:
        law = fall_mod.DragLaw.paper()
    if isinstance(law, fall_mod.DragLawFile):
        each = [law.law(f.sonde_type) for f in falls]
    else:
        each = [law] * len(falls)
    rey = any(x.reynolds for x in each) if reynolds is None else reynolds
    f = lambda v: jnp.asarray(np.asarray([float(x) for x in v]), dtype=dtype)  # noqa: E731
    return fall_mod.DragLaw(cd_scale=f([x.cd_scale for x in each]), beta=f([x.beta for x in each]),
                            re_ref=f([x.re_ref for x in each]), reynolds=rey)


def build_batch(datasets, *, model: str = "point", settings: FallSettings = FallSettings(),
                wind_w: str = "none", dt: float = 0.05, save_dt: float = 0.5,
                time_margin: float = 1.3, interp: str = "cubic", dtype=None,
                inertia_case: str = "I1") -> ReplayBatch:
    """Measured sondes -> a `ReplayBatch` (see the module docstring).

    **Arguments:**
    - `datasets`: reader datasets (`dropjax.io.read_batch(...).sondes`).
    - `model`: 'point' or 'alternative' (the alternative model flies the paper's coefficient
      tables, scaled to each file's area through CD; its geometry is the paper sonde's).
    - `settings`: which samples are a free fall, the height grid, the density (dry/moist).
    - `wind_w`: 'none' or 'aspen' (the file's w as the vertical wind).
    - `dt`, `save_dt`: RK4 step and saved spacing, s; `time_margin`: integrate this many
      times the longest measured fall.
    """
    falls, keep, rejected = [], [], []
    for ds in datasets:
        try:
            falls.append(measured_fall(ds, settings))
            keep.append(ds)
        except SoundingError as err:
            rejected.append((err.source, err.reason, err.code))
    if not falls:
        raise SoundingError("batch", "no sonde with a usable free fall"
                            + "".join(f"\n  {s}: {r}" for s, r, _ in rejected), "empty_batch")
    # one height grid length for all sondes (each keeps its own z0)
    tops = [max(float(np.nanmax(f.z)), f.z_start) for f in falls]
    z0s = [min(0.0, float(np.nanmin(np.asarray(ds["z"].values, float))
                          if np.isfinite(ds["z"].values).any() else 0.0)) for ds in keep]
    n_grid = max(int(math.ceil((t - z0) / settings.dz)) + 2 for t, z0 in zip(tops, z0s))
    airs, winds = [], []
    ok_falls = []
    for f, ds in zip(falls, keep):
        try:
            airs.append(profile_air(ds, settings, n=n_grid, dtype=dtype))
            winds.append(profile_wind(ds, settings, n=n_grid, w=wind_w, dtype=dtype))
            ok_falls.append(f)
        except ValueError as err:
            rejected.append((f.source, str(err), "no_sounding"))
    falls = ok_falls
    table = aero_mod.load_table(dtype=dtype)
    arr = lambda x: jnp.asarray(x, dtype=dtype)  # noqa: E731
    params = []
    for f, a in zip(falls, airs):
        params.append(models.SondeParams(
            mass=arr(f.mass), area=arr(f.area), air=a, g=arr(C.G), cd=arr(f.cd),
            inertia=arr(C.inertia(inertia_case, f.mass)), half_length=arr(C.HALF_LENGTH),
            aero=table, drag=None))
    wind = stack(winds)
    # every sonde's w at its start in one batched evaluation (vmap, not jit: the same operations
    # one by one as per sonde, so the same numbers; a Python loop of 1,000 small dispatches was
    # seconds at campaign scale)
    z_start = jnp.asarray([f.z_start for f in falls], dtype=wind.z0.dtype)
    w_start = np.asarray(jax.vmap(lambda w, z: w(0.0, z)[2])(wind, z_start), float)
    release = integrate.Release(
        z=arr([f.z_start for f in falls]),
        vz_offset=arr([f.vz_start for f in falls] - w_start),
        alpha0=arr(np.zeros(len(falls))))
    n_inner = int(round(save_dt / dt))
    n_save = int(math.ceil(time_margin * max(f.duration for f in falls) / save_dt)) + 1
    return ReplayBatch(falls=falls, model=models.get_model(model), params=stack(params),
                       wind=wind, release=release, z_ground=arr([f.z_end for f in falls]),
                       t_release=arr(np.zeros(len(falls))), dt=arr(dt), n_inner=n_inner,
                       n_save=n_save, interp=interp, rejected=rejected, settings=settings)


def compile_fly(batch: ReplayBatch, law=None):
    """`fly(batch, law)` compiled ahead of time: `(run, seconds to compile)`, `run()` the
    flight. The app times compilation and the flight apart with ONE flight (it flew twice,
    the first flight only to compile: at 1,000 sondes a wasted replay)."""
    import time

    drag = laws_for(batch.falls, law, dtype=batch.params.mass.dtype)
    params = dataclasses.replace(batch.params, drag=drag)
    args = (params, batch.wind, batch.t_release, batch.release, batch.z_ground, batch.dt)
    t0 = time.perf_counter()
    compiled = integrate.simulate_batch.lower(
        batch.model, *args, n_inner=batch.n_inner, n_save=batch.n_save, interp=batch.interp,
        checkpoint=False).compile()
    return (lambda: compiled(*args)), time.perf_counter() - t0


def fly(batch: ReplayBatch, law=None, *, checkpoint: bool = False, drag=None):
    """Integrate every sonde of `batch` under `law` (a `DragLaw`, a `DragLawFile`, or None for
    each file's constant CD) in one jitted call. `drag`: an already stacked `DragLaw` (as the
    fit passes it, traced). Returns the `Trajectory` (leading axis: sonde)."""
    if drag is None:
        drag = laws_for(batch.falls, law, dtype=batch.params.mass.dtype)
    params = dataclasses.replace(batch.params, drag=drag)
    return integrate.simulate_batch(batch.model, params, batch.wind, batch.t_release,
                                    batch.release, batch.z_ground, batch.dt, batch.n_inner,
                                    batch.n_save, batch.interp, checkpoint)
