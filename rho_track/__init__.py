"""rho-track: camera localization on OpenStreetMap over whole image sequences."""

from rho_track.errors import RhoTrackError

__version__ = "0.1.0"
__all__ = ["RhoTrackError", "__version__"]
