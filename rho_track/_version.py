"""The package version (one place; ``rho_track.__version__`` re-exports it)."""

__version__ = "0.1.0"
