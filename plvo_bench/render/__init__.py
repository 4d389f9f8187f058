"""Render layer: Mitsuba variant choice, scene building, HDR/GT rendering, camera model."""

from .camera_model import CameraImage, Exposure, apply_camera_model
from .photometry import Illuminance, RoadMeter, road_illuminance_lux
from .renderer import CameraGT, ConditionRenderer, GeometryRenderer, StereoGT, StereoHDR, render_seed
from .scene import sun_direction
from .variant import RenderError, VariantChoice, select_variant

__all__ = [
    "CameraGT",
    "CameraImage",
    "ConditionRenderer",
    "Exposure",
    "GeometryRenderer",
    "Illuminance",
    "RenderError",
    "RoadMeter",
    "StereoGT",
    "StereoHDR",
    "VariantChoice",
    "apply_camera_model",
    "render_seed",
    "road_illuminance_lux",
    "select_variant",
    "sun_direction",
]
