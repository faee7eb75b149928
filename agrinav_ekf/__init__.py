"""Back end 1: the paper's extended Kalman filter (Section V)."""
