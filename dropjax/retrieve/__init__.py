"""Wind retrieval from measured sondes: the paper's methods on real files, with uncertainty.

- `retrieve_sonde`, `RetrieveSettings`, `W_METHODS`, `U_METHODS` (`sonde.py`): conventional
  (ASPEN's) and Eq. 19 vertical winds under a drag law, raw/Find1/Find2 horizontal winds where
  the file has the sonde's velocity, the fall speed from the chosen source;
- `uncertainty.py`: the parts of every w's 1-sigma (noise estimated from the file, drag law,
  sonde scatter, density) and their correlation along the fall;
- `checks.py`: what the law did not see: fall-time closure, surface w, the height trend;
- `smooth_and_derivative`, `derivative_noise_gain` (`derivatives.py`): the GPS track's
  smoothing spline in time;
- `bands`, `band_coverage`, `figures` (`report.py`): the batch's 1 km bands, quicklooks;
- `sonde_dataset`, `gridded_dataset` (`layout.py`): a CF file per sonde and all sondes on an
  altitude grid, in pydropsonde's layout.
"""
from .derivatives import derivative_noise_gain, smooth_and_derivative
from .layout import gridded_dataset, sonde_dataset
from .report import BAND_M, band_coverage, bands, figures
from .sonde import (
                    FALL_SOURCES,
                    U_METHODS,
                    W_METHODS,
                    RetrievalError,
                    RetrieveSettings,
                    retrieve_sonde,
)

__all__ = ["retrieve_sonde", "RetrieveSettings", "RetrievalError", "W_METHODS", "U_METHODS",
           "FALL_SOURCES", "smooth_and_derivative", "derivative_noise_gain", "bands",
           "band_coverage", "sonde_dataset", "gridded_dataset", "figures", "BAND_M"]
