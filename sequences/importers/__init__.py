"""Importers of other formats into sequence logs (today: Mapillary, ``mapillary``)."""
