"""Physically modelled simulators with ground truth (calibration sessions; labeling scenes in issue 3)."""
