"""Sonde, tunnel and physical constants, with where each comes from.

All values are SI. They are plain Python floats here; code that uses them as
physical parameters turns them into arrays (`dropjax.simconfig`), so that a
changed value never recompiles and can be differentiated.

Sources: Li & Miller (2013), "The variation of the GPS dropwindsonde drag
coefficient ...", Theor. Appl. Climatol. (the paper), and the project notes
`shared/paper/NOTES.md` section 1, which restates them.
"""

from __future__ import annotations

#: Gravitational acceleration magnitude used by the paper and by ASPEN [m s^-2].
G = 9.8

#: Air density of the wind-tunnel coefficient reduction, also the simulation density [kg m^-3].
RHO_TUNNEL = 1.235

#: Reference (cross-section) area used to reduce the tunnel forces [m^2]. The paper
#: follows EDITSONDE so that the tunnel CD is comparable with Hock & Franklin's 0.61.
AREA = 0.0676

#: Half of the body length: the torque arm of the torque coefficient CT [m].
HALF_LENGTH = 0.2045

#: Body cylinder diameter [m] and height [m] (paper, Section 3.1).
BODY_DIAMETER = 0.0686
BODY_HEIGHT = 0.4089

#: Sonde mass [kg]. Not printed in the paper; derived from its I1 = 0.00498 kg m^2
#: with I1 = m (3 r^2 + h^2) / 12 for the cylinder above (NOTES section 1).
MASS = 0.35

#: Drag coefficient implied by Hock & Franklin's (1999) point-object fall rate.
CD_POINT = 0.61

#: Von Karman constant (log-law wind profile).
KARMAN = 0.4

#: Wall thickness of the I3 tube as a fraction of the outer radius. The paper says
#: "a thickness 10 % of that diameter", which gives 0.005045 kg m^2; 10 % of the
#: radius gives 0.005063, the printed 0.00506 (NOTES section 1). We follow the number.
I3_WALL_FRACTION_OF_RADIUS = 0.10

#: Inner-cylinder diameter of the I2 case as a fraction of the body diameter (paper).
I2_DIAMETER_FRACTION = 0.10

INERTIA_CASES = ("I1", "I2", "I3")


def cylinder_inertia(mass: float, radius: float, height: float, inner_radius: float = 0.0) -> float:
    """Moment of inertia of a (hollow) circular cylinder about a transverse axis
    through its centre: I = m (3 (r_o^2 + r_i^2) + h^2) / 12.

    **Arguments:**
    - `mass`: kg; `radius`, `inner_radius`: outer and inner radius, m; `height`: m.

    **Returns:** I in kg m^2.
    """
    return mass * (3.0 * (radius**2 + inner_radius**2) + height**2) / 12.0


def inertia(case: str, mass: float = MASS, diameter: float = BODY_DIAMETER,
            height: float = BODY_HEIGHT) -> float:
    """The paper's three inertia cases, computed from geometry and mass.

    - `I1`: mass spread uniformly through the body cylinder.
    - `I2`: mass in a slender solid cylinder of 10 % of the body diameter.
    - `I3`: mass in a tube of the body's outer diameter, wall 10 % of the radius.

    **Returns:** I in kg m^2 (paper: 0.00498, 0.00488, 0.00506).
    """
    r = 0.5 * diameter
    if case == "I1":
        return cylinder_inertia(mass, r, height)
    if case == "I2":
        return cylinder_inertia(mass, I2_DIAMETER_FRACTION * r, height)
    if case == "I3":
        r_in = (1.0 - I3_WALL_FRACTION_OF_RADIUS) * r
        return cylinder_inertia(mass, r, height, inner_radius=r_in)
    raise ValueError(f"inertia.case: unknown inertia case {case!r}; choose one of {INERTIA_CASES}")


#: Sonde presets, one table: name -> mass (kg), drag reference area (m^2), CD of the constant-CD
#: fall law, and the source. `paper`: Li & Miller (2013) (mass derived above); `RD41`, `mini`:
#: ASPEN's settings for the Vaisala RD41 and the mini sonde (NOTES section 1; the DropSondeMass,
#: ChuteArea and DragCoef attributes of the QC files in shared/data); `NOAA-HRD`: the HRD setting
#: quoted in NOTES section 1.
SONDES: dict[str, dict] = {
    "paper": {"mass": MASS, "area": AREA, "cd": CD_POINT,
              "source": "Li & Miller (2013); mass from their I1"},
    "RD41": {"mass": 0.320, "area": 0.0900, "cd": 0.61, "source": "ASPEN RD41 setting"},
    "mini": {"mass": 0.158, "area": 0.0400, "cd": 0.61, "source": "ASPEN mini-sonde setting"},
    "NOAA-HRD": {"mass": 0.430, "area": 0.0900, "cd": 0.63, "source": "NOAA HRD setting"},
}


def sonde_preset(name: str) -> dict:
    """The preset `name` of `SONDES` (a copy)."""
    if name not in SONDES:
        raise ValueError(f"sonde.preset = {name!r}: unknown; choose one of {list(SONDES)}")
    return dict(SONDES[name])
