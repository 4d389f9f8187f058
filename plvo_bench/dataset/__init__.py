"""The on-disk dataset format (see :mod:`plvo_bench.dataset.layout`), its writer and reader."""

from .layout import FORMAT_VERSION, SequenceLayout, frame_name
from .reader import Frame, Sequence
from .writer import FrameData, SequenceWriter, instances_from_objects, link_or_copy

__all__ = [
    "FORMAT_VERSION",
    "SequenceLayout",
    "frame_name",
    "Frame",
    "Sequence",
    "FrameData",
    "SequenceWriter",
    "instances_from_objects",
    "link_or_copy",
]
