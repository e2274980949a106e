"""What the loop says about its own answer (``dropjax.loop.adequacy``): the held-out coverage
test against nominal, the residual scan within height layers, and the verdict."""
from dataclasses import dataclass, field

import numpy as np
import pytest

from dropjax.loop.adequacy import coverage_test, residual_scan, verdict


@dataclass
class _Info:
    index: int
    type_label: str = "RD41"
    source_file: str = ""
    meta: dict = field(default_factory=dict)

    def group_label(self, key):
        return self.meta.get(key, "")


class _Batch:
    """Sondes released at 5-9 km falling at 10 m/s, 1 Hz: time since release at a height
    differs between sondes by up to 400 s."""

    def __init__(self, n_s=30, seed=0):
        rng = np.random.default_rng(seed)
        z, t, s = [], [], []
        for k in range(n_s):
            top = rng.uniform(5000.0, 9000.0)
            tt = np.arange(0.0, top / 10.0)
            z.append(top - 10.0 * tt), t.append(tt), s.append(np.full(tt.size, k))
        self.z, self.t, self.sonde = (np.concatenate(x) for x in (z, t, s))
        self.sonde = self.sonde.astype(int)
        self.n = self.z.size
        self.sondes = [_Info(k, source_file=f"D{k:03d}.nc") for k in range(n_s)]
        self.rng = rng

    def sonde_slices(self):
        return {int(k): np.flatnonzero(self.sonde == k) for k in np.unique(self.sonde)}

    def noise(self, sd=0.2):
        """Per-sonde red noise (a sonde's own w and drag), like real residuals."""
        out = np.empty(self.n)
        for k in range(len(self.sondes)):
            m = self.sonde == k
            out[m] = np.convolve(self.rng.normal(0, sd * 3, m.sum() + 20),
                                 np.ones(20) / 20 ** 0.5 / 3, "valid")[:m.sum()]
        return out


def test_coverage_at_nominal_is_not_flagged_and_under_coverage_is():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(20, 8))                      # 20 sondes x 8 bands, SD 1
    ok = {s: [(abs(x) <= 1, abs(x) <= 1.96) for x in row] for s, row in enumerate(v)}
    t = coverage_test(ok)
    assert not t["under_covered"] and abs(t["z_68"]) < 2.5 and abs(t["z_95"]) < 2.5
    wide = {s: [(abs(x) <= 0.5, abs(x) <= 0.98) for x in row] for s, row in enumerate(v)}
    assert coverage_test(wide)["under_covered"]       # intervals half as wide as the scatter
    assert coverage_test({0: ok[0], 1: ok[1]}) is None   # two sondes: not tested


def test_the_scan_finds_a_drag_that_grows_along_the_fall_and_nothing_in_noise():
    B = _Batch()
    V = np.full(B.n, 10.0)
    quiet = residual_scan([(B, B.noise(), V)])
    assert not any(s["flagged"] for s in quiet)
    # CD +10 % per 10 min: the fall speed 5 % slower per 600 s, -0.083 m/s per 100 s
    grown = B.noise() - 10.0 * 0.05 * B.t / 600.0
    scan = {s["covariate"]: s for s in residual_scan([(B, grown, V)])}
    t = scan["time since release (s, as the shared law has it)"]
    assert t["flagged"] and t["slope_ms"] == pytest.approx(-0.083, abs=3 * t["se_ms"])
    # a trend with height alone (a w profile, a law in Re) is not a trend within layers
    layered = B.noise() + 0.3 * np.sin(B.z / 1500.0)
    assert not any(s["flagged"] for s in residual_scan([(B, layered, V)]))


def test_a_sondes_own_drag_factor_is_not_a_trend_in_time():
    """A sonde 5 % fast reaches every height sooner: against the measured time its residual
    would trend; against the law's time (release height and the law) it does not."""
    B = _Batch(n_s=30, seed=5)
    q = 1.0 + 0.05 * B.rng.standard_normal(len(B.sondes))
    tops = 8000.0 + 200.0 * B.rng.random(len(B.sondes))   # released from about one height
    B.z = tops[B.sonde] - 10.0 * q[B.sonde] * B.t          # measured: q times the law's speed
    keep = B.z > 0
    B.z, B.t, B.sonde = B.z[keep], B.t[keep], B.sonde[keep]
    B.n = B.z.size
    resid = 10.0 * (q[B.sonde] - 1.0) + B.noise(0.05)
    scan = {s["covariate"]: s for s in residual_scan([(B, resid, np.full(B.n, 10.0))])}
    assert not scan["time since release (s, as the shared law has it)"]["flagged"]


def test_the_scan_finds_a_difference_between_flights():
    B = _Batch(n_s=20, seed=3)
    for i in B.sondes:
        i.meta = {"flight": "F1" if i.index < 10 else "F2"}
    i_meta = {i.index: i.meta["flight"] for i in B.sondes}
    V = np.full(B.n, 10.0)
    quiet = {s["covariate"]: s for s in residual_scan([(B, B.noise(), V)])}
    assert not quiet["flight (group of sondes)"]["flagged"]
    off = B.noise() + 0.3 * np.array([i_meta[k] == "F2" for k in B.sonde])
    scan = {s["covariate"]: s for s in residual_scan([(B, off, V)])}
    g = scan["flight (group of sondes)"]
    assert g["flagged"] and g["n_groups"] == 2
    assert "differs between the 2 flights" in verdict([], [], None, list(scan.values()))[
        "statement"]


def test_the_verdict_says_when_it_cannot_tell_and_when_the_model_misses_something():
    alt = [{"replace": "drag_vs_reynolds", "by": "drag_scale"}]
    cov_ok = {"under_covered": False, "share_inside_68": 0.7, "share_inside_95": 0.95,
              "z_68": 0.3, "z_95": 0.0}
    v = verdict(["drag_vs_reynolds"], alt, cov_ok, [])
    assert v["model_adequate"] is True and "cannot tell drag_vs_reynolds from drag_scale" \
        in v["statement"]
    bad = dict(cov_ok, under_covered=True, share_inside_68=0.4, z_68=-3.5)
    v = verdict(["drag_vs_reynolds"], [], bad, [])
    assert v["model_adequate"] is False and "not an established mechanism" in v["statement"]
    assert verdict([], [], None, [])["model_adequate"] is None
