"""Anatomy stage: the patient's label volume, per-structure meshes and nostrils, in millimetres (RAS)."""

from endonav._exports import lazy_exports

__all__ = [
    "Anatomy", "LabelEntry", "Nostril", "PhantomParams", "generate_phantom", "load_head", "load_label_volume",
    "load_mesh_dir", "resolve_head", "save_head",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.anatomy.model": ("Anatomy", "LabelEntry", "Nostril"),
    "endonav.anatomy.head": ("resolve_head",),
    "endonav.anatomy.phantom": ("PhantomParams", "generate_phantom"),
    "endonav.anatomy.headdir": ("load_head", "save_head"),
    "endonav.anatomy.loaders_volume": ("load_label_volume",),
    "endonav.anatomy.loaders_mesh": ("load_mesh_dir",),
})
