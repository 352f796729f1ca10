"""Lazy re-exports for the package's front doors (PEP 562 module ``__getattr__``).

``import endonav`` and ``import endonav.<stage>`` stay cheap (the CLI imports
every stage's commands at start-up; pinocchio, trimesh and Embree load only
when a name that needs them is first used), while ``endonav.plan_pass`` and
``endonav.planning.plan_pass`` name the same function as its own module does.
"""

from __future__ import annotations

import importlib

__all__ = ["lazy_exports"]


def lazy_exports(package: str, namespace: dict, exports: dict[str, tuple[str, ...]]):
    """``__getattr__`` and ``__dir__`` for a package whose public names live in its modules.

    Parameters
    ----------
    package : str
        The package's ``__name__``, for the error message.
    namespace : dict
        The package's ``globals()``: a name, once imported, is kept there.
    exports : dict of module name -> tuple of str
        Where each public name is defined.

    Returns
    -------
    (callable, callable)
        The module's ``__getattr__`` and ``__dir__``.
    """
    if any(isinstance(names, str) for names in exports.values()):  # ("name") is a string, not a tuple
        raise TypeError(f"{package}: exports must map each module to a tuple of names")
    where = {name: module for module, names in exports.items() for name in names}

    def __getattr__(name: str):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(where[name]), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(where))

    return __getattr__, __dir__
