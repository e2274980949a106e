"""Coefficient tables from smooth shapes, solved to meet the paper's statistics; and ensembles.

Li & Miller (2013, Figs. 4-8) print the wind-tunnel coefficients only as figures and a few
statistics (NOTES section 2). A table is built here from smooth analytic shapes at 31 angles
(-75 ... 75 deg, 5 deg steps) whose free amplitudes are solved so that it meets every statistic
that is a number; many shapes do, so `table_ensemble` draws the shape parameters at random and
keeps the draws that meet them all.

What the statistics pin: a smooth, monotone CD rise with the printed mean, std, minimum and
maximum is fixed to about +-0.003 at every knot (the family below with w, q random and no bump
moves it by no more than that). The ensemble's CD spread comes from what they leave open: the
targets anywhere within their printed precision (+-0.004), a shoulder or late rise of up to
+-0.04 (kept monotone), the drop from 70 to 75 deg, the wake asymmetry. CL and CT are much less
constrained (only ranges, means and signs are printed): their amplitudes and harmonics vary
most, and with them the trim angle and the pitch stiffness.

`scripts/build_aero_tables.py` writes the default shape (`Shape()`, member 0 of every ensemble)
to `dropjax/data/aero_{smooth,turbulent}.csv`.

Shapes (alpha in deg, a = radians(alpha), s = sin a, x = |alpha| / 70):

- parachute CD: 0.48 + e (cos 2a - <cos 2a>) + A s |s|^p: nearly constant (mean 0.48 exactly),
  lower at negative alpha where the parachute sits in the body's wake (the paper's asymmetry).
- body CD: c0 + k g(x), g = (1 - w) sin^2(pi/2 x^gamma)^beta + w sin(pi/2 x)^q + (b/k) phi(x)
  (cross-flow drag, largest near 70 deg), phi a Gaussian bump at angle m of width d less its
  chord (0 at 0 and 70 deg): a shoulder (b > 0) or a late rise (b < 0) of the curve. Beyond
  70 deg (the 75 deg knot) g falls by `end_drop` / k. c0 = CD_min - CD_chute(0) (system minimum
  at 0 deg), k fixed by the system maximum at +70 deg; the exponents gamma, beta are solved
  (scipy least_squares) for the system mean and standard deviation (population, over the
  knots). The shipped table has w = b = 0 and no `end_drop`, targets 0.51, 0.80, 0.65, 0.099.
- body CL: L s |s| cos a + L3 sin 3a (cross-flow lift, positive for positive alpha).
- parachute CL: C3 sin 3a + C5 sin 5a + constant; the constant is solved for the system mean
  0.0011 (the parachute-weight asymmetry).
- body CT: T sin 2a + T4 sin 4a (destabilising Munk-type moment).
- parachute CT: -P s / sin 75deg + P3 sin 3a + constant (restoring); the constant is solved for
  the system mean 0.0033.
- whole system = body + parachute for every coefficient.

Turbulent flow (grid turbulence, tested at 15 ... 75 deg, symmetric behaviour assumed): the body
is unchanged, the parachute CD is lower by 0.025 and its CL by 0.02, the positive side is
mirrored onto the negative one (`turbulent_table`).
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import least_squares

ALPHA = np.arange(-75.0, 75.0 + 1e-9, 5.0)
COLUMNS = ["alpha_deg",
           "CD_system", "CL_system", "CT_system",
           "CD_body", "CL_body", "CT_body",
           "CD_chute", "CL_chute", "CT_chute"]

# NOTES section 2 targets (smooth flow)
CD_MEAN, CD_STD, CD_MIN, CD_MAX, CHUTE_CD = 0.65, 0.099, 0.51, 0.80, 0.48
CL_MEAN, CT_MEAN = 0.0011, 0.0033

# ranges of the randomised shape parameters (uniform); the defaults are the shipped table
RANGES = dict(cd_mean=(0.646, 0.654), cd_std=(0.0986, 0.0994), cd_min=(0.506, 0.514),
              cd_max=(0.796, 0.804), chute_even=(-0.004, 0.004), chute_asym=(0.003, 0.015),
              chute_asym_pow=(0.5, 2.0), skew_mix=(0.0, 0.5), skew_pow=(1.0, 4.0),
              bump=(-0.04, 0.04), bump_deg=(25.0, 55.0), bump_width=(6.0, 12.0),
              end_drop=(0.002, 0.04), cl_body=(0.30, 0.48), cl_body3=(-0.03, 0.03),
              cl_chute3=(-0.07, 0.07), cl_chute5=(-0.02, 0.02), ct_body=(0.03, 0.075),
              ct_body4=(-0.01, 0.01), ct_chute=(0.30, 0.37), ct_chute3=(-0.025, 0.025))


@dataclasses.dataclass(frozen=True)
class Shape:
    """Shape parameters of one table (see the module docstring); defaults: the shipped table.

    `cd_*`: the system CD targets (mean, std, min at 0 deg, max at +70 deg); `end_drop`: CD at
    +75 deg below the +70 deg maximum (`None`: what the exponents give, about 0.01).
    """

    cd_mean: float = CD_MEAN
    cd_std: float = CD_STD
    cd_min: float = CD_MIN
    cd_max: float = CD_MAX
    chute_even: float = 0.0
    chute_asym: float = 0.012
    chute_asym_pow: float = 1.0
    skew_mix: float = 0.0
    skew_pow: float = 1.0
    bump: float = 0.0
    bump_deg: float = 40.0
    bump_width: float = 8.0
    end_drop: float | None = None
    cl_body: float = 0.45
    cl_body3: float = 0.0
    cl_chute3: float = 0.05
    cl_chute5: float = 0.0
    ct_body: float = 0.07
    ct_body4: float = 0.0
    ct_chute: float = 0.395
    ct_chute3: float = 0.0


def chute_cd(alpha_deg, shape: Shape = Shape()):
    """Parachute drag coefficient at `alpha_deg` (deg)."""
    a = np.radians(alpha_deg)
    s = np.sin(a)
    if shape.chute_asym_pow == 1.0:
        cd = CHUTE_CD + shape.chute_asym * s * np.abs(s)
    else:
        cd = CHUTE_CD + shape.chute_asym * s * np.abs(s) ** shape.chute_asym_pow
    if shape.chute_even:
        cd = cd + shape.chute_even * (np.cos(2 * a) - np.cos(2 * np.radians(ALPHA)).mean())
    return cd


def _bump(x, shape: Shape):
    """Gaussian bump at `bump_deg` less its chord, so it is 0 at 0 and 70 deg (and beyond)."""
    c, w = shape.bump_deg / 70.0, shape.bump_width / 70.0
    gauss = lambda t: np.exp(-(((t - c) / w) ** 2))  # noqa: E731
    return np.where(x <= 1.0, gauss(x) - (1.0 - x) * gauss(0.0) - x * gauss(1.0), 0.0)


def body_cd(alpha_deg, gamma, beta, shape: Shape = Shape()):
    """Body drag coefficient at `alpha_deg` for the cross-flow exponents `gamma`, `beta`."""
    c0 = 0.03 + (shape.cd_min - CD_MIN) + (CHUTE_CD - chute_cd(0.0, shape))
    k = shape.cd_max - c0 - chute_cd(70.0, shape)  # the shape is 1 at 70 deg
    x = np.abs(alpha_deg) / 70.0
    xx = x if shape.end_drop is None else np.minimum(x, 1.0)  # beyond 70 deg: set below
    g = np.sin(0.5 * np.pi * xx**gamma) ** (2 * beta)
    if shape.skew_mix:
        u = np.sin(0.5 * np.pi * np.minimum(x, 2.0 - x))
        g = (1.0 - shape.skew_mix) * g + shape.skew_mix * u**shape.skew_pow
    if shape.bump:
        g = g + shape.bump / k * _bump(x, shape)
    if shape.end_drop is not None:
        g = np.where(x > 1.0, 1.0 - shape.end_drop / k * ((x - 1.0) / (5.0 / 70.0)) ** 2, g)
    return c0 + k * g


def solve_shape(shape: Shape = Shape(), x0=(1.0, 1.0), bounds=((0.2, 0.2), (5.0, 5.0))):
    """Cross-flow exponents (gamma, beta) giving the system CD mean and std of `shape`.

    **Arguments:** `shape` the other parameters and the targets; `x0` the starting exponents;
    `bounds` their (lower, upper) bounds.

    **Returns:** `(x, cost)`: the exponents, array (2,), and the least-squares cost.
    """
    cd_c = chute_cd(ALPHA, shape)

    def f(x):
        cd = body_cd(ALPHA, *x, shape) + cd_c
        return [cd.mean() - shape.cd_mean, cd.std() - shape.cd_std]
    sol = least_squares(f, x0=list(x0), bounds=bounds, xtol=1e-14, ftol=1e-14)
    return sol.x, sol.cost


def smooth_table(exponents, shape: Shape = Shape()) -> dict:
    """Body and parachute coefficients (unrounded) at `ALPHA` for solved `exponents`.

    **Returns:** dict of the six arrays `CD_body, CL_body, CT_body, CD_chute, CL_chute, CT_chute`.
    """
    a = np.radians(ALPHA)
    s = np.sin(a)
    cd_b = body_cd(ALPHA, *exponents, shape)
    cd_c = chute_cd(ALPHA, shape)
    cl_b = shape.cl_body * s * np.abs(s) * np.cos(a) + shape.cl_body3 * np.sin(3 * a)
    cl_c = shape.cl_chute3 * np.sin(3 * a) + shape.cl_chute5 * np.sin(5 * a)
    ct_b = shape.ct_body * np.sin(2 * a) + shape.ct_body4 * np.sin(4 * a)
    ct_c = -shape.ct_chute * s / np.sin(np.radians(75.0)) + shape.ct_chute3 * np.sin(3 * a)
    # the constants that give the system means (the odd parts' mean is ~1e-17 on these knots)
    cl_c = cl_c + (CL_MEAN - (cl_b + cl_c).mean())
    ct_c = ct_c + (CT_MEAN - (ct_b + ct_c).mean())
    return dict(CD_body=cd_b, CL_body=cl_b, CT_body=ct_b,
                CD_chute=cd_c, CL_chute=cl_c, CT_chute=ct_c)


def turbulent_table(smooth: dict) -> dict:
    """The grid-turbulence table from a smooth one (symmetric, lower parachute CD and CL)."""
    t = dict(smooth)
    # symmetric: mirror the positive side (tested 15..75) onto the negative side
    idx = np.searchsorted(ALPHA, np.abs(ALPHA))
    sign = np.sign(ALPHA) + (ALPHA == 0)
    c0 = {k: v[ALPHA == 0][0] for k, v in t.items()}
    for k in t:
        if k.startswith("CD"):  # even in alpha
            t[k] = t[k][idx]
        else:  # odd about the value at 0 (keeps the small constant asymmetry)
            t[k] = sign * (t[k][idx] - c0[k]) + c0[k]
    t["CD_chute"] = t["CD_chute"] - 0.025
    t["CL_chute"] = t["CL_chute"] - 0.02
    return t


def columns(table: dict, decimals: int | None = None) -> dict:
    """All ten CSV columns (`COLUMNS`): the angles, the system sums and the parts.

    **Arguments:** `table` from `smooth_table` / `turbulent_table`; `decimals`: round each value
    as the CSV's `%.5f` does (`float(f"{v:.5f}")`), so a member equals its written file.

    **Returns:** dict of numpy arrays keyed by `COLUMNS`.
    """
    full = {"alpha_deg": ALPHA}
    for c in ("CD", "CL", "CT"):
        full[f"{c}_system"] = table[f"{c}_body"] + table[f"{c}_chute"]
    full.update(table)
    if decimals is not None:
        fmt = f"{{:.{decimals}f}}"
        full = {k: np.array([float(fmt.format(v)) for v in full[k]]) for k in COLUMNS}
    return {k: full[k] for k in COLUMNS}


def trim_point(cols: dict) -> tuple[float, float]:
    """Trim angle (CT_system = 0) and pitch slope there, from the natural cubic spline.

    **Returns:** `(alpha_trim_deg, dCT/dalpha per radian)`; NaN if CT has no sign change
    from + to - between adjacent knots (no restoring trim).
    """
    ct = cols["CT_system"]
    down = np.nonzero((ct[:-1] > 0) & (ct[1:] <= 0))[0]
    if down.size != 1:
        return float("nan"), float("nan")
    spl = CubicSpline(np.radians(cols["alpha_deg"]), ct, bc_type="natural")
    i = int(down[0])
    roots = [r for r in spl.roots(extrapolate=False)
             if np.radians(ALPHA[i]) <= r <= np.radians(ALPHA[i + 1])]
    r = roots[0]
    return float(np.degrees(r)), float(spl(r, 1))


def check(cols: dict) -> list[str]:
    """The NOTES section 2 statistics a table misses (empty list: it meets them all).

    Numbers are met within their printed precision (half a unit of the last printed digit;
    the CD coefficient of variation 15.2-15.3 %), words ("about 0.03", "within +-0.1") as in
    `tests/test_aero.py`.

    **Returns:** a list of human-readable failures.
    """
    a, cd = cols["alpha_deg"], cols["CD_system"]
    bad = []

    def need(ok, what):
        if not ok:
            bad.append(what)
    need(abs(cd.mean() - CD_MEAN) <= 0.005, f"CD mean {cd.mean():.4f} != 0.65")
    need(abs(cd.std() - CD_STD) <= 0.0005, f"CD std {cd.std():.5f} != 0.099")
    need(0.1515 <= cd.std() / cd.mean() <= 0.1535, "CD std/mean not 15.2-15.3 %")
    need(a[cd.argmin()] == 0 and abs(cd.min() - CD_MIN) <= 0.005, "CD min not 0.51 at 0 deg")
    need(a[cd.argmax()] == 70 and abs(cd.max() - CD_MAX) <= 0.005, "CD max not 0.80 at +70 deg")
    rise = np.diff(cd[(a >= 0) & (a <= 70)]), np.diff(cd[(a <= 0) & (a >= -70)][::-1])
    need(min(r.min() for r in rise) >= 0, "CD does not rise monotonically from 0 to 70 deg")
    need((cd[np.abs(a) < 30] < 0.605).all(), "CD not clearly below 0.61 inside +-30 deg")
    need((cd[np.abs(a) > 60] > 0.61).all(), "CD not above 0.61 beyond +-60 deg")
    asym = cd[a > 0] - cd[a < 0][::-1]
    need(asym.min() >= 0 and 0 < asym.max() < 0.03, "CD asymmetry not slight and lower at -alpha")
    ch = cols["CD_chute"]
    need(abs(ch.mean() - CHUTE_CD) <= 0.005 and np.ptp(ch) < 0.05, "parachute CD not ~0.48")
    need(np.abs(cols["CL_chute"]).max() <= 0.1, "parachute CL beyond +-0.1")
    big = np.abs(a) >= 10
    for part, lim in (("chute", 0.4), ("system", 0.4)):
        ct = cols[f"CT_{part}"]
        need(np.abs(ct).max() <= lim, f"{part} CT beyond +-{lim}")
        need((np.sign(ct[big]) == -np.sign(a[big])).all(), f"{part} CT not restoring")
    body = cols["CD_body"]
    need(abs(body[a == 0][0] - 0.03) <= 0.005, "body CD(0) not about 0.03")
    need(abs(body[np.abs(a) == 70].max() - 0.32) <= 0.02 and body.max() <= 0.35,
         "body CD not about 0.32 near 70 deg")
    need(np.abs(cols["CL_body"]).max() <= 0.2, "body CL beyond +-0.2")
    need(np.abs(cols["CT_body"]).max() <= 0.08, "body CT beyond +-0.08")
    need(abs(cols["CL_system"].mean() - CL_MEAN) <= 5e-5, "system CL mean != 0.0011")
    need(abs(cols["CT_system"].mean() - CT_MEAN) <= 5e-5, "system CT mean != 0.0033")
    need(np.abs(cols["CL_system"]).max() <= 0.2, "system CL beyond +-0.2")
    trim, slope = trim_point(cols)
    need(np.isfinite(trim) and abs(trim) < 10 and slope < 0, "no restoring trim within 10 deg")
    return bad


def draw_shape(rng: np.random.Generator) -> Shape:
    """Shape parameters drawn uniformly from `RANGES` (in the order of `Shape`'s fields)."""
    return Shape(**{k: float(rng.uniform(*RANGES[k])) for k in RANGES})


def build(shape: Shape = Shape(), flow: str = "smooth"):
    """The table of `shape`, solved, as CSV columns rounded to 5 decimals.

    **Returns:** `(cols, cost)`: the `columns` dict and the least-squares cost of the CD solve.
    """
    if shape == Shape():  # the shipped table, bit for bit
        x, cost = solve_shape(shape)
    else:
        x, cost = solve_shape(shape, (3.24, 0.25), ((0.05, 0.05), (20.0, 20.0)))
    table = smooth_table(x, shape)
    if flow == "turbulent":
        table = turbulent_table(table)
    return columns(table, decimals=5), cost


@functools.lru_cache(maxsize=16)
def _ensemble(n: int, seed: int, flow: str) -> tuple:
    rng = np.random.default_rng(seed)
    members, tries = [build(Shape(), flow)[0]], 0
    while len(members) < n:
        tries += 1
        if tries > 50 * n:
            raise RuntimeError(f"table_ensemble: only {len(members)} of {n} draws met the "
                               f"statistics in {tries - 1} tries (seed={seed})")
        shape = draw_shape(rng)
        if not 0.1516 <= shape.cd_std / shape.cd_mean <= 0.1534:  # 15.2-15.3 %
            continue
        cols, cost = build(shape, "smooth")
        if cost > 1e-16 or check(cols):
            continue
        members.append(cols if flow == "smooth" else build(shape, flow)[0])
    return tuple(members)


def table_ensemble(n: int = 30, seed: int = 0, flow: str = "smooth") -> list[dict]:
    """`n` coefficient tables that all meet the NOTES section 2 statistics (`check`).

    Member 0 is the shipped table (`Shape()`); members 1 ... n-1 are shapes drawn from `RANGES`
    with `numpy.random.default_rng(seed)`, solved, and kept when they meet every statistic
    (the turbulent members are the turbulent versions of the same smooth draws). Cached per
    process; deterministic in `seed`.

    **Arguments:** `n` members; `seed`; `flow` 'smooth' or 'turbulent'.

    **Returns:** list of dicts of numpy arrays keyed by `COLUMNS` (copies; 5 decimals).
    """
    if flow not in ("smooth", "turbulent"):
        raise ValueError(f"aero.flow: unknown flow {flow!r}; choose 'smooth' or 'turbulent'")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"table_ensemble: n must be a positive integer, got n={n!r}")
    return [{k: v.copy() for k, v in m.items()} for m in _ensemble(n, int(seed), flow)]


def summary(members: list[dict]) -> dict:
    """Per-member CD(0), CD(+70), trim angle (deg) and pitch slope at trim (per rad).

    **Returns:** dict of numpy arrays, one value per member.
    """
    rows = []
    for m in members:
        a, cd = m["alpha_deg"], m["CD_system"]
        rows.append((cd[a == 0][0], cd[a == 70][0], *trim_point(m)))
    r = np.array(rows)
    return dict(cd0=r[:, 0], cd70=r[:, 1], trim_deg=r[:, 2], slope=r[:, 3])
