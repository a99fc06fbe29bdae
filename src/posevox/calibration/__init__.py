"""posevox.calibration."""
