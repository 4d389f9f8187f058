"""World layer: seeded procedural towns, their 3D line ground truth and the ego drive.

Public API::

    from plvo_bench.world import build_world, plan_drive, plot_world_topview
    world = build_world(spec.world, seed)            # World (plvo_bench.world.types)
    drive = plan_drive(world, spec.drive, spec.camera, seed)
"""

from .drive import plan_drive
from .town import build_world, plot_world_topview, triangle_count
from .types import SEMANTICS, Actor, Cylinder, Drive, Light, LineSet, Material, World, WorldObject

__all__ = [
    "build_world",
    "plan_drive",
    "plot_world_topview",
    "triangle_count",
    "SEMANTICS",
    "Actor",
    "Cylinder",
    "Drive",
    "LineSet",
    "Light",
    "Material",
    "World",
    "WorldObject",
]
