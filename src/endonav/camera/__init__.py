"""Camera stage: Embree ray casting, the virtual endoscope's images and observations."""

from endonav._exports import lazy_exports

__all__ = [
    "EndoscopeView", "Observations", "RayCaster", "caster_for", "render_view",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.camera.rays": ("RayCaster", "caster_for"),
    "endonav.camera.render": ("EndoscopeView", "render_view"),
    "endonav.camera.observe": ("Observations",),
})
