"""Back end 2: GTSAM fixed-lag smoother (IMU preintegration, velocity factors,
colored-noise GPS bias states)."""
