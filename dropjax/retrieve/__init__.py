"""Wind retrieval from measured sondes: the paper's methods on real files, with uncertainty.

- `retrieve_sonde`, `RetrieveSettings`, `W_METHODS`, `U_METHODS` (`sonde.py`): conventional
  (ASPEN's) and Eq. 19 vertical winds under a drag law, raw/Find1/Find2 horizontal winds where
  the file has the sonde's velocity, 1-sigma uncertainties;
- `smooth_and_derivative`, `derivative_noise_gain` (`derivatives.py`): the GPS track's
  smoothing spline in time;
- `bands`, `sonde_dataset`, `figures` (`report.py`): the batch's 1 km bands, a CF file per
  sonde, quicklooks.
"""
from .derivatives import derivative_noise_gain, smooth_and_derivative
from .report import BAND_M, bands, figures, sonde_dataset
from .sonde import U_METHODS, W_METHODS, RetrievalError, RetrieveSettings, retrieve_sonde

__all__ = ["retrieve_sonde", "RetrieveSettings", "RetrievalError", "W_METHODS", "U_METHODS",
           "smooth_and_derivative", "derivative_noise_gain", "bands", "sonde_dataset",
           "figures", "BAND_M"]
