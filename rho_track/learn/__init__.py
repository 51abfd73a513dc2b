"""Learning a RHO model: training samples (``data``), Lightning training (``train``),
single-frame evaluation (``evaluate``) and temperature calibration (``calibrate``).

Above ``rho_track.model`` and the libraries (``sequences`` renders and reads the training
datasets); independent of ``rho_track.pipeline``.
"""
