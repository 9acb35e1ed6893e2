"""caal: 4D radar-camera calibration and radar auto-labeling (4D-CAAL)."""

from caal.errors import CaalError

__version__ = "0.1.0"
__all__ = ["CaalError", "__version__"]
