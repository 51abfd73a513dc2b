"""Localizing sequence logs: per-frame volumes (``volumes``), the per-frame loop of
filter and smoother (``sequential``), the ``localize`` job and its result log,
``report`` (metrics, tables, ``plots``) and the ``demo``.

Above ``rho_track.model`` and the libraries (``filters``, ``sequences``); independent of
``rho_track.learn``.
"""
