"""Per-sample features of measured falls, flattened over sondes (NumPy, no global state).

One :class:`FallSamples` holds every usable sample of a set of sondes as flat arrays: height,
p, T, rh, the densities (dry, moist, ISA, constant), dynamic viscosity (Sutherland), the
measured sonde vertical velocity ``vz`` and its smoothed time derivative ``az`` (the z'' of
Eq. 19), time since release, the sonde's fall-model settings (m, A, CD from the file
attributes) and bookkeeping: the sonde index, the within-sonde block (for fitting per-sonde
parameters on one half of a held-out sonde and scoring them on the other) and contiguous
segments (for the noise model).

A sample is usable when p, T, vz and a height are finite, ``t >= t_min_s`` and it is a free
fall by the one selector of measured falls (``sounding.free_fall_mask``: after
``skip_record_start_s`` of the vz record, faster than ``min_fall_speed``, which drops the splash
and the last samples on the surface).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..atmosphere import (
    R_DRY_ASPEN_QC,
    TUNNEL_RHO,
    constant_rho,
    rho_dry,
    rho_moist,
    standard_atmosphere_rho,
    sutherland_mu,
)
from ..constants import G
from ..fall import chute_diameter
from ..sounding import free_fall_mask

__all__ = [
    "GROUP_KEYS",
    "FallSamples",
    "FeatureSettings",
    "G",
    "SegmentIndex",
    "SondeInfo",
    "build_samples",
    "chute_diameter",
    "smoothed_derivative",
    "sonde_meta",
    "sonde_samples",
    "sutherland_mu",
]

# Re-exported here (the loop's names): `G` = `dropjax.constants.G`, ASPEN's g (reproduces its
# w_wind, docs/real_data.md section 5); `sutherland_mu` = `dropjax.atmosphere.sutherland_mu`;
# `chute_diameter` = `dropjax.fall.chute_diameter` (the Reynolds length sqrt(4 A / pi)).


def smoothed_derivative(t, y, window_s: float):
    """d y / d t by a local linear fit over ``t +- window_s / 2`` (time-based, so gaps are
    handled: a window holds whatever samples fall into it; fewer than 2 gives NaN; at 2 Hz
    and 1 s it is the central difference, one-sided at the ends of a record)."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = t.size
    if n < 3:
        return np.full(n, np.nan)
    h = 0.5 * window_s + 1e-3  # a little slack: time stamps jitter by float rounding
    lo = np.searchsorted(t, t - h, side="left")
    hi = np.searchsorted(t, t + h, side="right")
    tc = t - t[0]
    c0 = np.concatenate([[0.0], np.cumsum(np.ones(n))])
    c1 = np.concatenate([[0.0], np.cumsum(tc)])
    c2 = np.concatenate([[0.0], np.cumsum(tc * tc)])
    cy = np.concatenate([[0.0], np.cumsum(y)])
    cty = np.concatenate([[0.0], np.cumsum(tc * y)])
    m = c0[hi] - c0[lo]
    st, stt = c1[hi] - c1[lo], c2[hi] - c2[lo]
    sy, sty = cy[hi] - cy[lo], cty[hi] - cty[lo]
    den = m * stt - st * st
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (m * sty - st * sy) / den
    slope[(m < 2) | ~(np.abs(den) > 1e-12)] = np.nan
    return slope


@dataclass(frozen=True)
class FeatureSettings:
    """Which samples are used and how the derived features are made."""

    t_min_s: float = 0.0          # first seconds after release left out (0: all)
    skip_record_start_s: float = 0.0  # seconds left out after each sonde's first valid vz
    #   (ASPEN QC: its filtered dz is off by +16 m/s at the start of its record, ~0 after 9 s:
    #   a filter edge, not sonde motion; the app's default is 10 s, docs/loop.md)
    min_fall_speed: float = 2.0   # m/s; slower samples (splash, on the surface) left out
    accel_window_s: float = 1.0   # d vz / dt window (1 s: the central difference at 2 Hz)
    block_s: float = 10.0         # within-sonde interleaved blocks (per-sonde parameters)
    r_dry: float = R_DRY_ASPEN_QC  # J/kg/K, 287.0: ASPEN's files use it (docs/real_data.md 5)
    rho_constant: float = TUNNEL_RHO  # kg m^-3 (1.235), the baseline variants' 'constant' density
    min_samples: int = 100        # a sonde with fewer usable samples is rejected by the loop
    thin: int = 1                 # keep every thin-th usable sample


@dataclass
class SondeInfo:
    """One sonde of a :class:`FallSamples` set."""

    index: int
    sonde_id: str
    source_file: str
    sonde_type: str
    mass_kg: float
    chute_area_m2: float
    drag_coef: float
    n: int
    z_top_m: float
    t_first_s: float
    meta: dict = field(default_factory=dict)   # the grouping labels (GROUP_KEYS) from the file

    def group_label(self, key: str) -> str:
        """The sonde's group under ``key`` (one of ``GROUP_KEYS``: the file's ``Flight``
        attribute, else its launch date; the launch date; the platform; the project; the
        sonde lot: model and revision, else the type), '' where the file says nothing."""
        return str(self.meta.get(key, "") or "")

    @property
    def type_label(self) -> str:
        """The sonde type's name (the file's ``sonde_type``), or one made of its fall-model
        settings where the file names none ('', 'other', 'unknown')."""
        if self.sonde_type not in ("", "other", "unknown"):
            return self.sonde_type
        return f"m{self.mass_kg:.3f}kg_A{self.chute_area_m2:.4f}m2_CD{self.drag_coef:.2f}"

    def as_dict(self) -> dict:
        out = {k: (float(v) if isinstance(v, (np.floating, float)) else v)
               for k, v in self.__dict__.items()}
        out["type_label"] = self.type_label
        return out


#: What a batch can be grouped by (``EffectSettings.group_by``; ``drag_scale_by_group``).
GROUP_KEYS = ("flight", "date", "platform", "project", "lot")


def sonde_meta(attrs: dict, type_label: str = "") -> dict:
    """The grouping labels of one sonde from its file's attributes (readers' layout)."""
    date = str(attrs.get("launch_time", "") or "")[:10].replace("-", "")
    lot = " ".join(str(attrs.get(k, "") or "") for k in ("SondeModel", "sonde_rev")).strip()
    return {"flight": str(attrs.get("flight", "") or "") or date, "date": date,
            "platform": str(attrs.get("platform", "") or ""),
            "project": str(attrs.get("project", "") or ""),
            "lot": lot or type_label}


_ARRAYS = ("sonde", "t", "z", "p", "T", "rh", "vz", "az", "rho_dry", "rho_moist", "rho_isa",
           "rho_const", "mu", "mass", "area", "cd", "diam", "block", "seg")


class SegmentIndex:
    """Samples ordered by (segment, time), with each sample's position within its segment (the
    noise model's recursion runs over this order)."""

    def __init__(self, seg: np.ndarray, t: np.ndarray):
        self.order = np.lexsort((t, seg))
        seg = seg[self.order]
        first = np.ones(seg.size, bool)
        first[1:] = seg[1:] != seg[:-1]
        starts = np.flatnonzero(first)
        self.first = first                                  # first sample of its segment
        self.start_of = starts[np.cumsum(first) - 1]        # segment start (ordered index)
        self.k = np.arange(seg.size) - self.start_of + 1    # 1 at the start


@dataclass
class FallSamples:
    """Flat per-sample arrays over a set of sondes (see the module docstring). The arrays are
    not modified after construction (``mask`` and ``take`` make new sets), so derived indices
    are cached."""

    sonde: np.ndarray
    t: np.ndarray
    z: np.ndarray
    p: np.ndarray
    T: np.ndarray
    rh: np.ndarray
    vz: np.ndarray
    az: np.ndarray
    rho_dry: np.ndarray
    rho_moist: np.ndarray
    rho_isa: np.ndarray
    rho_const: np.ndarray
    mu: np.ndarray
    mass: np.ndarray
    area: np.ndarray
    cd: np.ndarray
    diam: np.ndarray
    block: np.ndarray
    seg: np.ndarray
    sondes: list[SondeInfo] = field(default_factory=list)

    @property
    def n(self) -> int:
        return int(self.t.size)

    @property
    def meas(self) -> np.ndarray:
        """Measured fall speed, -vz (m/s, positive down)."""
        return -self.vz

    def rho(self, source: str) -> np.ndarray:
        return {"dry": self.rho_dry, "moist": self.rho_moist, "isa": self.rho_isa,
                "constant": self.rho_const}[source]

    @property
    def sonde_ids(self) -> np.ndarray:
        """The distinct sonde indices present, sorted."""
        return np.unique(self.sonde)

    @cached_property
    def segment_index(self) -> SegmentIndex:
        """The (segment, time) ordering of the samples, computed once per set."""
        return SegmentIndex(self.seg, self.t)

    def take(self, sonde_indices) -> FallSamples:
        """The samples of the given sondes (indices into ``sondes``; infos are kept whole)."""
        keep = np.isin(self.sonde, np.asarray(list(sonde_indices), dtype=int))
        return self.mask(keep)

    def mask(self, keep) -> FallSamples:
        """The samples where ``keep`` is true (sonde infos are kept whole)."""
        keep = np.asarray(keep, dtype=bool)
        return FallSamples(**{k: getattr(self, k)[keep] for k in _ARRAYS}, sondes=self.sondes)

    def with_meas(self, meas) -> FallSamples:
        """The same samples with the measured fall speed replaced by ``meas`` (m/s, positive
        down): the pseudo-observations of the robust fit."""
        return dataclasses.replace(self, vz=-np.asarray(meas, float))

    def type_counts(self) -> dict[str, int]:
        """Sondes per type label, most common first (ties by name)."""
        present = {int(s) for s in self.sonde_ids}
        c: dict[str, int] = {}
        for i in self.sondes:
            if i.index in present:
                c[i.type_label] = c.get(i.type_label, 0) + 1
        return dict(sorted(c.items(), key=lambda kv: (-kv[1], kv[0])))

    def group_counts(self, key: str) -> dict[str, int]:
        """Sondes per group under ``key`` (``SondeInfo.group_label``), most common first
        (ties by name); sondes whose files name no group are left out."""
        present = {int(s) for s in self.sonde_ids}
        c: dict[str, int] = {}
        for i in self.sondes:
            g = i.group_label(key)
            if i.index in present and g:
                c[g] = c.get(g, 0) + 1
        return dict(sorted(c.items(), key=lambda kv: (-kv[1], kv[0])))

    def sonde_slices(self) -> dict[int, np.ndarray]:
        """sonde index -> sample indices (in time order)."""
        out: dict[int, np.ndarray] = {}
        order = np.argsort(self.sonde, kind="stable")
        s_sorted = self.sonde[order]
        bounds = np.flatnonzero(np.diff(s_sorted)) + 1
        for chunk in np.split(order, bounds):
            if chunk.size:
                out[int(self.sonde[chunk[0]])] = chunk
        return out


def sonde_samples(ds, settings: FeatureSettings = FeatureSettings()) -> dict[str, np.ndarray]:
    """The usable samples of one sonde dataset (readers' layout) as a dict of arrays."""
    a = ds.attrs
    t = np.asarray(ds["time"].values, dtype=np.float64)
    vz = np.asarray(ds["vz"].values, dtype=np.float64)
    p = np.asarray(ds["p"].values, dtype=np.float64)
    T = np.asarray(ds["T"].values, dtype=np.float64)
    z = np.asarray(ds["z"].values, dtype=np.float64)
    zg = np.asarray(ds["z_geopotential"].values, dtype=np.float64)
    z = np.where(np.isfinite(z), z, zg)
    rh = np.asarray(ds["rh"].values, dtype=np.float64)
    rh = np.clip(np.where(np.isfinite(rh), rh, 0.0), 0.0, 1.0)  # no RH (top): dry
    # the derivative uses every finite vz (before the other cuts)
    okv = np.isfinite(vz)
    az = np.full(t.shape, np.nan)
    az[okv] = smoothed_derivative(t[okv], vz[okv], settings.accel_window_s)
    usable = (np.isfinite(p) & np.isfinite(T) & np.isfinite(z) & (p > 0) & (T > 100)
              & np.isfinite(az) & (t >= settings.t_min_s))
    ok = free_fall_mask(t, vz, a, settings.skip_record_start_s, settings.min_fall_speed, usable)
    idx = np.flatnonzero(ok)
    if settings.thin > 1:
        idx = idx[:: settings.thin]
    return {"t": t[idx], "z": z[idx], "p": p[idx], "T": T[idx], "rh": rh[idx], "vz": vz[idx],
            "az": az[idx]}


def _segments(t: np.ndarray, dt_nominal: float) -> np.ndarray:
    if t.size == 0:
        return np.zeros(0, dtype=int)
    breaks = np.diff(t) > 1.5 * dt_nominal
    return np.concatenate([[0], np.cumsum(breaks)]).astype(int)


def build_samples(datasets, settings: FeatureSettings = FeatureSettings()):
    """Features of many sondes -> ``(FallSamples, rejected)``; ``rejected`` lists ``(source_file,
    reason, code)`` for sondes the loop cannot use (no fall-model settings, too few usable
    samples); they never stop the set."""
    parts, infos, rejected = [], [], []
    seg_offset = 0
    for ds in datasets:
        a = ds.attrs
        src = str(a.get("source_file", "") or a.get("sonde_id", "?"))
        m, area, cd = (float(a.get(k, np.nan)) for k in ("mass_kg", "chute_area_m2", "drag_coef"))
        if not (np.isfinite(m) and np.isfinite(area) and np.isfinite(cd)
                and m > 0 and area > 0 and cd > 0):
            rejected.append((src, f"no fall-model settings: mass_kg={m}, chute_area_m2={area}, "
                                  f"drag_coef={cd} (D files: pass sonde_params)",
                             "no_sonde_params"))
            continue
        try:
            s = sonde_samples(ds, settings)
        except Exception as exc:  # a malformed dataset must not stop the set
            rejected.append((src, f"unusable dataset ({type(exc).__name__}: {exc})",
                             "bad_dataset"))
            continue
        if s["t"].size < settings.min_samples:
            rejected.append((src, f"{s['t'].size} usable fall-speed samples (finite p, T, vz, z; "
                                  f"t >= {settings.t_min_s:g} s; falling faster than "
                                  f"{settings.min_fall_speed:g} m/s) < {settings.min_samples}",
                             "too_few_samples"))
            continue
        k = len(infos)
        n = s["t"].size
        dtn = float(np.median(np.diff(s["t"]))) if n > 1 else 0.5
        seg = _segments(s["t"], dtn) + seg_offset
        seg_offset = int(seg.max()) + 1
        s.update(sonde=np.full(n, k), mass=np.full(n, m), area=np.full(n, area),
                 cd=np.full(n, cd), seg=seg,
                 block=(np.floor(s["t"] / settings.block_s).astype(int) % 2))
        parts.append(s)
        infos.append(SondeInfo(index=k, sonde_id=str(a.get("sonde_id", "")), source_file=src,
                               sonde_type=str(a.get("sonde_type", "")), mass_kg=m,
                               chute_area_m2=area, drag_coef=cd, n=n,
                               z_top_m=float(np.max(s["z"])), t_first_s=float(s["t"][0]),
                               meta=sonde_meta(a, str(a.get("sonde_type", "")))))
    if not parts:
        empty = {k: np.zeros(0) for k in _ARRAYS}
        for k in ("sonde", "block", "seg"):
            empty[k] = np.zeros(0, dtype=int)
        return FallSamples(**empty, sondes=[]), rejected
    cat = {k: np.concatenate([p_[k] for p_ in parts]) for k in parts[0]}
    p, T, rh, z = cat["p"], cat["T"], cat["rh"], cat["z"]
    samples = FallSamples(
        sonde=cat["sonde"].astype(int), t=cat["t"], z=z, p=p, T=T, rh=rh, vz=cat["vz"],
        az=cat["az"], rho_dry=rho_dry(p, T, settings.r_dry), rho_moist=rho_moist(p, T, rh),
        rho_isa=standard_atmosphere_rho(z), rho_const=constant_rho(z, settings.rho_constant)
        * np.ones_like(z), mu=sutherland_mu(T), mass=cat["mass"], area=cat["area"],
        cd=cat["cd"], diam=chute_diameter(cat["area"]), block=cat["block"].astype(int),
        seg=cat["seg"].astype(int), sondes=infos)
    return samples, rejected
