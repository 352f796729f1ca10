"""Validation of objectives against the patient's scene graph.

An objective may only name a structure that exists in this anatomy on that
side; otherwise the command is rejected with a one-line reason that lists what
is available. The interpreter talks to the scene graph only through
:class:`SceneView`, built from anything with the scene graph's JSON shape
(``SceneGraph.to_json()``: ``{"structures": [{"structure", "side",
"location": {"EN", "LS", "RF"}, "text", ...}], ...}``), so the same code
validates the offline interpreter's and the LLM's objectives.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import lru_cache

from endonav.anatomy.ontology import SIDES, STRUCTURES, Side
from endonav.command.objective import NEVER_TARGETS, Objective
from endonav.errors import EndoNavError
from endonav.scene.buckets import AXES, phrase

# What a surgeon can ask for besides structures (listed in every rejection).
MOTIONS_HELP = ("or move the view: look up/down, toward the septum/lateral wall, advance/go deeper, "
                "withdraw/pull back, with 'slightly', 'moderately' or 'considerably'")


class CommandRejected(EndoNavError):
    """A command endonav will not carry out; ``category`` says why.

    Categories: ``empty``, ``too_long`` (over the length limits of
    :mod:`endonav.command.rules`), ``meaningless``, ``outside_anatomy``, ``not_in_head``,
    ``not_a_target`` (the nostril), ``action``, ``distance``, ``override``, ``ambiguous``,
    ``no_side``, ``refused`` (the LLM agent declined). ``reason`` is the message without the
    list of what endonav can do (:func:`reject` appends it).
    """

    def __init__(self, category: str, message: str, reason: str | None = None):
        super().__init__(message)
        self.category = category
        self.reason = message if reason is None else reason


@dataclass(frozen=True)
class SceneView:
    """What the interpreter needs of a scene graph: which (structure, side) exist, where, and its text.

    Attributes
    ----------
    locations : dict (structure, side) -> {"EN", "LS", "RF"} floats
        Signed normalized location of each structure in the frame of the
        cavity of ``side`` (shared structures appear once per side).
    texts : tuple of str
        One descriptive sentence per structure (the scene description).
    atlas : bool
        True when built from :data:`endonav.command.region.TYPICAL_LOCATIONS`
        (no head given).
    describe : callable or None
        The scene graph's own whole-head description (called only for the LLM prompt).
    """

    locations: dict[tuple[str, str], dict[str, float]]
    texts: tuple[str, ...] = ()
    atlas: bool = False
    describe: Callable[[], str] | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_scene(cls, scene) -> "SceneView":
        """Adapt a ``SceneGraph`` (anything with ``to_json()``), its JSON dict, or a SceneView."""
        if isinstance(scene, SceneView):
            return scene
        for seen, view in _RECENT:  # the same graph object again (one session, many commands)
            if seen is scene:
                return view
        data = scene.to_json() if hasattr(scene, "to_json") else scene
        if not isinstance(data, Mapping) or "structures" not in data:
            raise TypeError("expected a SceneGraph or its to_json() dict with a 'structures' list")
        cavities = data.get("cavities") or {}
        locations: dict[tuple[str, str], dict[str, float]] = {}
        texts: list[str] = []
        for s in data["structures"]:
            name = s["structure"]
            sides = SIDES if s.get("side") is None else (s["side"],)
            for side in sides:
                locations.setdefault((name, side), _centre_location(s, cavities.get(side)))
            if s.get("text"):
                texts.append(str(s["text"]))
        describe = scene.description if callable(getattr(scene, "description", None)) else None
        view = cls(locations=locations, texts=tuple(texts), describe=describe)
        if hasattr(scene, "to_json"):  # frozen SceneGraph objects only; a dict may be edited in place
            _RECENT[:] = [(scene, view)] + _RECENT[:3]
        return view

    @classmethod
    def atlas_view(cls) -> "SceneView":
        """The ontology-level scene: every inspection target on both sides at its typical location."""
        return _atlas_view()


    def has(self, structure: str, side: Side | None) -> bool:
        """True when the structure exists on that side (shared ones: seen from that side)."""
        return (structure, side) in self.locations

    def location(self, structure: str, side: Side) -> dict[str, float]:
        """Normalized signed location of a structure in the frame of the ``side`` cavity."""
        return self.locations[(structure, side)]

    def targets(self) -> list[tuple[str, str]]:
        """(structure, side) pairs a command may name, in ontology order."""
        order = list(STRUCTURES)
        keys = [k for k in self.locations if k[0] not in NEVER_TARGETS]
        return sorted(keys, key=lambda k: (order.index(k[0]), k[1]))

    def sides(self) -> tuple[str, ...]:
        """Sides that have at least one target."""
        return tuple(s for s in SIDES if any(k[1] == s for k in self.targets()))

    def available_text(self) -> str:
        """``"nasal septum (left, right), middle turbinate (left, right), ..."``: what can be inspected."""
        by_name: dict[str, list[str]] = {}
        for name, side in self.targets():
            by_name.setdefault(name, []).append(side)
        parts = []
        for name, sides in by_name.items():
            parts.append(f"{STRUCTURES[name].display} ({', '.join(sides)})")
        return ", ".join(parts)

    def description(self) -> str:
        """The scene description for the LLM prompt (the graph's own text, else one sentence per structure)."""
        return self.describe() if self.describe is not None else "\n".join(self.texts)

    def capabilities(self) -> str:
        """The one-line list of what endonav can do on this head (ends every rejection)."""
        return f"I can inspect: {self.available_text()}; {MOTIONS_HELP}"


def scene_view(scene=None) -> SceneView:
    """The interpreter's view of a scene (None: the ontology atlas)."""
    return SceneView.atlas_view() if scene is None else SceneView.from_scene(scene)


@lru_cache(maxsize=1)
def _atlas_view() -> SceneView:
    from endonav.command.region import TYPICAL_LOCATIONS

    locations = {(name, side): dict(loc) for name, loc in TYPICAL_LOCATIONS.items() for side in SIDES}
    texts = []
    for (name, side), loc in locations.items():
        info = STRUCTURES[name]
        who = f"The {side} {info.display}" if info.sided else f"The {info.display} (seen from the {side} side)"
        where = ", ".join(phrase(axis, loc[axis]) for axis in AXES)
        texts.append(f"{who} typically lies {where} relative to the {side} nasal-cavity center.")
    return SceneView(locations=locations, texts=tuple(texts), atlas=True)


_RECENT: list = []  # (scene object, its SceneView) of the last few scenes adapted


def _centre_location(node: Mapping, cavity: Mapping | None) -> dict[str, float]:
    """Normalized cavity-frame coordinates of a node's ellipsoid centre (its ``location`` without frames)."""
    if cavity is not None and node.get("center_mm") is not None:
        d = [float(a) - float(b) for a, b in zip(node["center_mm"], cavity["center_mm"])]
        out = {}
        for axis in AXES:
            a = cavity["axes"][axis]
            out[axis] = sum(x * y for x, y in zip(d, a)) / float(cavity["radii_mm"][axis])
        return out
    return {axis: float(node["location"][axis]) for axis in AXES}


def reject(category: str, reason: str, scene: SceneView) -> CommandRejected:
    """A :class:`CommandRejected` whose message is ``<reason>; I can inspect: ...``."""
    end = "" if reason.endswith(("?", ".")) else "."
    return CommandRejected(category, f"{reason}{end} {scene.capabilities()}", reason)


def check_target(structure: str, side: Side | None, scene: SceneView) -> None:
    """Raise :class:`CommandRejected` unless ``structure`` can be inspected on ``side`` in this head."""
    info = STRUCTURES.get(structure)
    if info is None or structure in NEVER_TARGETS:
        raise reject("not_in_head", f"{structure!r} is not something endonav can inspect", scene)
    if side is None:
        raise reject("no_side", f"which side for the {info.display}? say 'left' or 'right' "
                     "(or set the session side with --side)", scene)
    if not scene.has(structure, side):
        where = "this head" if not scene.atlas else "endonav's anatomy"
        on = f" on the {side} side" if info.sided and any(k[0] == structure for k in scene.locations) else ""
        raise reject("not_in_head", f"there is no {info.display}{on} in {where}", scene)


def validate_objective(objective: Objective, scene: SceneView) -> Objective:
    """Check an objective against the scene; returns it unchanged or raises :class:`CommandRejected`."""
    if objective.kind == "structure":
        check_target(objective.structure, objective.side, scene)
    elif objective.side is not None and objective.side not in scene.sides():
        raise reject("not_in_head", f"this head has no {objective.side} nasal cavity", scene)
    return objective
