"""Calibration of the IMU installation and the magnetometer (paper Section III)."""
