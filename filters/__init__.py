"""Sequential estimation over RHO volumes: particle filter, grid filter, GTSAM smoother."""
