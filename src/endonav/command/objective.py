"""The visualization objective: what a surgeon's command asks the endoscope to show.

An :class:`Objective` is the typed, validated output of command interpretation
(paper, "Language-Guided Examination Goal Generation"). It names either an
anatomical target (``kind="structure"``) or a motion direction relative to the
cavity axes (``kind="direction"``), and carries the predicted tip region: one
bucket of :mod:`endonav.scene.buckets` per cavity axis ``EN``, ``LS``, ``RF``,
which :func:`endonav.scene.buckets.interval` maps deterministically to a
normalized interval ``[l, u]`` that the viewpoint stage scales by the cavity
radii into the tip search region.

The offline interpreter and the LLM agent produce exactly this schema; the
JSON schema published by :func:`objective_json_schema` is the one sent to the
LLM as structured output (``endonav interpret --schema`` prints it).

Field conventions
-----------------
* ``structure``: canonical ontology name (``"middle_turbinate"``), null for
  direction objectives.
* ``side``: the nasal side the endoscope works in. For sided structures it is
  the structure's side; shared structures (septum, nasopharynx) get the
  approach side; direction objectives get the session side (may be null).
* ``magnitude``: for direction objectives how far to move (``slightly``,
  ``moderately`` (default), ``considerably``, ``extremely``); structure
  objectives carry ``"center"`` (no motion amount).
* ``region``: for direction objectives ``center`` on every axis (the motion is
  relative to the current view; the viewpoint stage applies it).
"""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, model_validator

from endonav.anatomy.ontology import STRUCTURES
from endonav.scene.buckets import AXES, DIRECTIONS, MAGNITUDE_ORDER

# Structures that are never inspection targets even when a head has them.
NEVER_TARGETS = frozenset({"exterior", "nostril"})

# Literal types built from the shared tables, so the schema lists every legal value.
StructureName = Literal[tuple(n for n in STRUCTURES if n not in NEVER_TARGETS)]  # type: ignore[valid-type]
DirectionName = Literal[tuple(DIRECTIONS)]  # type: ignore[valid-type]
MagnitudeName = Literal[tuple(MAGNITUDE_ORDER)]  # type: ignore[valid-type]


def _axis_buckets(axis: str) -> tuple[str, ...]:
    ends = AXES[axis]
    return ("center",) + tuple(f"{m}_{d}" for d in ends for m in MAGNITUDE_ORDER if m != "center")


ENBucket = Literal[_axis_buckets("EN")]  # type: ignore[valid-type]
LSBucket = Literal[_axis_buckets("LS")]  # type: ignore[valid-type]
RFBucket = Literal[_axis_buckets("RF")]  # type: ignore[valid-type]


class Region(BaseModel):
    """Predicted tip region: one bucket per cavity axis (``"center"`` or ``"<magnitude>_<direction>"``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    EN: ENBucket = Field(description="Bucket on the entry (-) to nasopharynx (+) axis.")
    LS: LSBucket = Field(description="Bucket on the lateral (-) to septal (+) axis.")
    RF: RFBucket = Field(description="Bucket on the roof (-) to floor (+) axis.")

    @classmethod
    def center(cls) -> "Region":
        """The cavity-centre region (every axis ``"center"``)."""
        return cls(EN="center", LS="center", RF="center")

    def to_json(self) -> dict:
        """JSON-serializable dict ``{"EN": ..., "LS": ..., "RF": ...}``."""
        return self.model_dump()


class Objective(BaseModel):
    """One structured visualization objective (see module docstring for field conventions)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: Literal["structure", "direction"] = Field(
        description="'structure' to view an anatomical target, 'direction' to move the view along a cavity axis."
    )
    structure: Optional[StructureName] = Field(
        description="Canonical structure name for kind='structure'; null for kind='direction'."
    )
    side: Optional[Literal["left", "right"]] = Field(
        description="Nasal side worked in: the structure's side, the approach side for shared structures, "
        "or the session side for directions (null when unknown)."
    )
    direction: Optional[DirectionName] = Field(
        description="Motion direction for kind='direction'; null for kind='structure'."
    )
    magnitude: MagnitudeName = Field(
        description="How far to move for kind='direction' (default 'moderately'); 'center' for kind='structure'."
    )
    region: Region = Field(description="Predicted tip region, one bucket per cavity axis.")
    source: Literal["rules", "llm"] = Field(description="Which interpreter produced this objective.")
    text: str = Field(description="The words of the command this objective came from.")

    @model_validator(mode="after")
    def _consistent(self) -> "Objective":
        if self.kind == "structure":
            if self.structure is None or self.direction is not None:
                raise ValueError("kind='structure' needs a structure and direction=null")
            if self.side is None:
                raise ValueError("kind='structure' needs a side (the approach side for shared structures)")
        else:
            if self.direction is None or self.structure is not None:
                raise ValueError("kind='direction' needs a direction and structure=null")
            if self.magnitude == "center":
                raise ValueError("kind='direction' needs a magnitude other than 'center'")
        return self

    def to_json(self) -> dict:
        """JSON-serializable dict of every field."""
        return self.model_dump(mode="json")

    def describe(self) -> str:
        """One line for people: ``"inspect the left middle turbinate"``, ``"move slightly toward the roof"``."""
        from endonav.scene.buckets import DIRECTION_NOUNS

        if self.kind == "structure":
            info = STRUCTURES[self.structure]
            if info.sided:
                return f"inspect the {self.side} {info.display}"
            return f"inspect the {info.display} (from the {self.side} side)" if self.side else f"inspect the {info.display}"
        side = f" ({self.side} side)" if self.side else ""
        return f"move {self.magnitude} toward the {DIRECTION_NOUNS[self.direction]}{side}"


class ObjectiveList(BaseModel):
    """Top-level reply of the LLM agent: the objectives of one command, in the order spoken."""

    model_config = ConfigDict(extra="forbid")

    objectives: list[Objective] = Field(description="Objectives in the order the surgeon gave them.")
    rejection: Optional[str] = Field(
        description="Null when the command is carried out; otherwise a one-line reason why not "
        "(objectives must then be empty)."
    )


def objective_json_schema() -> dict:
    """JSON schema of :class:`Objective` (what ``endonav interpret --schema`` prints)."""
    return Objective.model_json_schema()


def objective_list_json_schema() -> dict:
    """JSON schema of the LLM reply ``{"objectives": [Objective, ...]}``."""
    return ObjectiveList.model_json_schema()

