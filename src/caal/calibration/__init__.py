"""Radar-camera extrinsic calibration: camera features, radar features, solver, session pipeline."""


class FeatureNotFound(Exception):
    """A pose's feature could not be extracted; the pose is skipped with ``reason``."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)
