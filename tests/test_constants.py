"""Sonde constants: inertia cases from geometry, terminal speeds (NOTES section 1)."""
import pytest

from dropjax import constants as C
from dropjax import fall


@pytest.mark.parametrize("case, paper", [("I1", 0.00498), ("I2", 0.00488), ("I3", 0.00506)])
def test_inertia_cases_match_paper(case, paper):
    # Li & Miller (2013), caption of Fig. 9: I1 = 0.00498, I2 = 0.00488, I3 = 0.00506 kg m^2
    assert C.inertia(case) == pytest.approx(paper, rel=5e-3)


def test_inertia_ordering_follows_mass_distribution():
    # mass nearer the axis (I2) < uniform (I1) < mass at the rim (I3)
    assert C.inertia("I2") < C.inertia("I1") < C.inertia("I3")


def test_unknown_inertia_case_is_named():
    with pytest.raises(ValueError, match="I4"):
        C.inertia("I4")


def test_point_terminal_speed_formula():
    # NOTES section 1: sqrt(2 m g / (rho A CD)) = 11.61 m/s at rho = 1.235, CD = 0.61
    vt = float(fall.terminal_speed(C.MASS, C.RHO_TUNNEL, C.AREA, C.CD_POINT))
    assert vt == pytest.approx(11.61, abs=0.01)
