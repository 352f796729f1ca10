"""Web stage: the viser page to talk to the scope and watch it move."""

from endonav._exports import lazy_exports

__all__ = [
    "ViewerApp", "serve",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.web.app": ("ViewerApp", "serve"),
})
