"""Real ocean data read onto the chart: current forecasts and the seafloor (issue 12).

The readers return arrays in the chart's NED frame (docs/data.md):

- :func:`read_forecast` -> :class:`Forecast`: a CF NetCDF current forecast (CMEMS, HYCOM,
  a regional model) as u_north, v_east (nt, nz, nx, ny) on a node grid over the chart, with
  the interpolation rule the engine mirrors (:meth:`Forecast.sample`) and a frozen 2-D
  ``engine.current.CurrentField`` at any time and depth (:meth:`Forecast.at`).
- :func:`read_bathymetry` -> :class:`Bathymetry`: a GEBCO-style NetCDF or a GeoTIFF as the
  seafloor depth at every chart cell; :func:`depth_limits` gives the deepest allowed depth
  and the cells too shallow to enter.

Every bad file raises :class:`DataFileError` (a ``maps.errors.InputError``) naming the file
and the problem.
"""

from ocean.bathymetry import Bathymetry, DepthLimits, depth_limits, read_bathymetry
from ocean.errors import DataFileError
from ocean.forecast import Forecast, read_forecast

__all__ = ["Forecast", "read_forecast", "Bathymetry", "DepthLimits", "read_bathymetry",
           "depth_limits", "DataFileError"]
