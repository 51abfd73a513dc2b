"""Sequence logs (MCAP), importers, and synthetic sequences rendered from OSM."""
