"""Scene-graph stage: ellipsoid frames of cavities and structures, their descriptors and descriptions."""

from endonav._exports import lazy_exports

__all__ = [
    "SceneGraph", "build_scene_graph", "describe_scene",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.scene.graph": ("SceneGraph", "build_scene_graph"),
    "endonav.scene.describe": ("describe_scene",),
})
