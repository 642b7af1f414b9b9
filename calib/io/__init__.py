"""Files for rigcal and for other systems: calibration.yaml, OpenCV, ROS, Kalibr, JSON, ray tables."""

from typing import Any

__all__ = ["calibration_from_dict", "calibration_to_dict", "read_calibration", "write_calibration"]


def __getattr__(name: str) -> Any:
    # calibration.yaml's reader and writer are imported when asked for: a detection worker that
    # reads images only (io.images) must not pay for the calibration models and SciPy
    if name in __all__:
        from . import calibration_yaml

        return getattr(calibration_yaml, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
