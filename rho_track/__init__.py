"""rho-track: camera localization on OpenStreetMap over whole image sequences."""

from .errors import RhoTrackError

__version__ = "0.1.0"
__all__ = ["RhoTrackError", "__version__"]
