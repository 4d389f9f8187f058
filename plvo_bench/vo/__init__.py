"""Stereo point+line visual odometry back end."""

from . import orbslam3_runner  # noqa: F401  (registers the ORB-SLAM3 peer in peers.EXTERNAL_RUNNERS)
from .methods import MethodError, MethodSpec, get_method, list_methods, load_methods_toml, register_method
from .pipeline import StereoVO, VOConfigError, run_vo
from .types import FrameRecord, VOResult

__all__ = [
    "run_vo",
    "StereoVO",
    "VOConfigError",
    "MethodSpec",
    "MethodError",
    "get_method",
    "list_methods",
    "register_method",
    "load_methods_toml",
    "FrameRecord",
    "VOResult",
]
