"""What surgeons say: the phrase lexicon of the offline interpreter.

Every phrase the interpreter knows maps to one :class:`Lexeme` (a category and
a value): structure names and their clinical synonyms (built on
:data:`endonav.anatomy.ontology.STRUCTURES` ``synonyms`` and extended here),
abbreviations, known anatomy that is outside the nose or absent from a head,
direction words, magnitude words, side words, actions endonav does not perform,
attempts to override its rules, distance units and filler words.

Misspellings are handled by :func:`correct_token`: a token that is not a known
word is replaced by the closest known word within an edit distance (optimal
string alignment, so swapped letters count once) of 1 for 5–6 letters and 2
for 7 or more; shorter tokens must match exactly (too many short English words
are one letter from an anatomy word). Candidates are found with a deletion
index (SymSpell), so a lookup costs microseconds. Words that are real English
words near an anatomy word (``light`` / ``right``) are listed as fillers so
they are never "corrected". The work per token is bounded: a token longer than
the longest indexed word plus the edit distance cannot be within that distance
of any word, so it is not looked up at all, and a shorter one looks up at most
:func:`max_lookup_keys` deletion keys (:func:`spelling_lookup` reports the work).
"""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal, get_args

from endonav.anatomy.ontology import STRUCTURES


#: What a recognized phrase is. ``structure`` / ``ambiguous`` / ``absent`` / ``outside``: anatomy (known,
#: several structures, absent from this head, outside the nose); ``direction``, ``magnitude``, ``side``,
#: ``side_noun`` ("nostril"), ``view`` / ``motion`` (look vs move verbs), ``away``, ``through``: how to
#: move; ``action`` (what endonav does not do), ``override`` / ``override_object`` / ``injection``
#: (attempts to change its rules); ``unit`` / ``number`` / ``quantity``: distances; ``and`` /
#: ``separator`` / ``comma``: how commands chain; ``switch`` (change sides), ``including`` (a listed
#: part of a pass), ``filler``.
LexemeCategory = Literal[
    "structure", "ambiguous", "absent", "outside", "direction", "magnitude", "side", "side_noun", "view",
    "motion", "away", "through", "action", "override", "override_object", "injection", "unit", "number",
    "quantity", "and", "separator", "comma", "switch", "including", "filler",
]
LEXEME_CATEGORIES: frozenset[str] = frozenset(get_args(LexemeCategory))


@dataclass(frozen=True)
class Lexeme:
    """A recognized phrase: a category and its value.

    Attributes
    ----------
    category : LexemeCategory
        What the phrase is (see :data:`LexemeCategory`); any other string is refused.
    value : str
        The canonical value (structure name, direction, magnitude, side, display name...).
    bias : tuple of (axis, direction) pairs
        For structure parts ("head of the middle turbinate", "nasal floor"): one
        bucket step of the predicted region toward each direction.
    context : bool
        True for abbreviations that are also ordinary words ("it", "im", "mm"):
        they count only in upper case or after "the" or a side word.
    """

    category: LexemeCategory
    value: str = ""
    bias: tuple[tuple[str, str], ...] = ()
    context: bool = False

    def __post_init__(self) -> None:
        if self.category not in LEXEME_CATEGORIES:  # a new category must be documented in the type first
            raise ValueError(f"unknown lexeme category {self.category!r}; expected one of {sorted(LEXEME_CATEGORIES)}")


def fold(text: str) -> str:
    """Lower case without accents: ``"Rosenmüller"`` → ``"rosenmuller"``."""
    text = unicodedata.normalize("NFKD", text)
    return "".join(c for c in text if not unicodedata.combining(c)).lower()


# ---------------------------------------------------------------------------
# Structures
# ---------------------------------------------------------------------------

_TURBINATE_WORDS = ("turbinate", "turbinates", "concha", "conchae", "turbinal", "turbinals")

EXTRA_SYNONYMS: dict[str, tuple[str, ...]] = {
    "nasal_cavity": (
        "nasal cavity", "nasal cavities", "whole cavity", "entire cavity", "whole nose", "nasal passages",
        "airway", "overview", "overall view", "general view", "survey", "nasal cavum", "cavum nasi",
        "inside of the nose",
    ),
    "septum": (
        "vomer", "septal spur", "spur", "septal deviation", "deviated septum", "septal cartilage",
        "quadrangular cartilage", "septum nasi", "septal surface",
    ),
    "inferior_turbinate": (
        "inferior turbinate", "inferior turbinates", "inf turbinate", "inferior conchae", "lower concha",
        "inferior nasal turbinate", "ITs", "i t",
    ),
    "middle_turbinate": (
        "middle turbinate", "middle turbinates", "mid turbinate", "mid turbinates", "middle conchae",
        "middle nasal turbinate", "concha bullosa", "MTs", "m t",
    ),
    "inferior_meatus": (
        "inferior meatus", "inferior meati", "valve of hasner", "hasner valve", "hasner's valve",
        "nasolacrimal duct", "nasolacrimal duct opening", "opening of the nasolacrimal duct",
        "lacrimal duct opening", "inf meatus", "lower meatus",
    ),
    "middle_meatus": (
        "middle meatus", "middle meati", "mid meatus", "uncinate", "uncinate process", "ethmoid bulla",
        "ethmoidal bulla", "bulla ethmoidalis", "bulla", "hiatus semilunaris", "semilunar hiatus",
        "maxillary ostium", "natural ostium", "ethmoid infundibulum", "infundibulum", "ostiomeatal",
        "osteomeatal", "ostio meatal complex",
    ),
    "nasopharynx": (
        "nasopharynx", "naso pharynx", "nasopharyngeal space", "nasopharyngeal wall", "back of the nose",
        "fossa of rosenmueller", "fossa rosenmuller", "rosenmuller", "rosenmuller's fossa",
        "lateral pharyngeal recess", "adenoid", "adenoid tissue", "posterior pharyngeal wall", "npx",
        "pns", "nasopharyngeal",
    ),
    "eustachian_tube": (
        "eustachian tube", "eustachian tubes", "eustachian", "eustachian orifice", "eustachian opening",
        "eustachian tube opening", "opening of the eustachian tube", "orifice of the eustachian tube",
        "opening of the auditory tube", "pharyngeal opening of the auditory tube", "tubal torus",
        "torus tubarius", "tubal opening", "tubal cushion", "tube", "tube opening", "et orifice",
        "et opening", "salpingopharyngeal fold", "ets", "auditory tube orifice", "tuba",
    ),
    "choana": (
        "choana", "choanae", "choanal", "choanal arch", "choanal opening", "choanal aperture",
        "posterior aperture", "posterior nares", "back opening of the nose",
    ),
    # Present only in some heads (public CT segmentations): accepted when the head has them.
    "maxillary_sinus": ("maxillary sinus", "maxillary sinuses", "maxillary antrum", "antrum of highmore"),
    "sphenoid_sinus": ("sphenoid sinus", "sphenoid", "sphenoidal sinus", "sphenoid sinuses"),
    "oropharynx": ("oropharynx", "oro pharynx"),
    "hypopharynx": ("hypopharynx",),
    "soft_palate": ("soft palate", "velum"),
    "hard_palate": ("hard palate",),
}

# Abbreviations that are also ordinary English ("look at it", "I'm", "5 mm").
CONTEXT_ABBREVIATIONS = frozenset({"it", "im", "mm"})

# Parts of a structure: (phrase prefixes, region bias).
_PART_PREFIXES: tuple[tuple[tuple[str, ...], tuple[tuple[str, str], ...]], ...] = (
    (("head of the", "head of", "anterior end of the", "anterior end of", "front of the", "front end of the",
      "anterior part of the", "anterior aspect of the", "anterior"), (("EN", "entry"),)),
    (("tail of the", "tail of", "posterior end of the", "posterior end of", "back end of the",
      "posterior part of the", "posterior aspect of the", "posterior"), (("EN", "nasopharynx"),)),
)

# Relative phrases that name a different structure: "under the middle turbinate" is the middle meatus.
_BENEATH = ("under the", "under", "beneath the", "beneath", "below the", "below", "underneath the",
            "underneath", "lateral to the", "lateral to")

NASAL_CAVITY_PARTS: dict[str, tuple[tuple[str, str], ...]] = {
    "nasal floor": (("RF", "floor"),), "floor of the nose": (("RF", "floor"),),
    "floor of the nasal cavity": (("RF", "floor"),), "nasal cavity floor": (("RF", "floor"),),
    "floor of the cavity": (("RF", "floor"),),
    "nasal roof": (("RF", "roof"),), "roof of the nose": (("RF", "roof"),),
    "roof of the nasal cavity": (("RF", "roof"),), "roof of the cavity": (("RF", "roof"),),
    "nasal valve": (("EN", "entry"),), "internal nasal valve": (("EN", "entry"),),
    "internal valve": (("EN", "entry"),), "limen nasi": (("EN", "entry"),),
    "front of the nose": (("EN", "entry"),), "anterior nasal cavity": (("EN", "entry"),),
    "posterior nasal cavity": (("EN", "nasopharynx"),), "back of the nasal cavity": (("EN", "nasopharynx"),),
    "posterior cavity": (("EN", "nasopharynx"),),
}

# Generic words that do not say which structure.
AMBIGUOUS: dict[str, str] = {
    **{w: "turbinate" for w in _TURBINATE_WORDS},
    "meatus": "meatus", "meati": "meatus", "meatuses": "meatus",
    "sinus": "sinus", "sinuses": "sinus", "paranasal sinuses": "sinus",
}
AMBIGUOUS_HINTS = {
    "turbinate": "which turbinate: the middle or the inferior?",
    "meatus": "which meatus: the middle or the inferior?",
    "sinus": "which sinus? this head's sinuses are not reachable through the nostril",
}

# Nasal anatomy that exists in people but not in endonav's heads (no label for it).
ABSENT_NASAL: tuple[str, ...] = (
    "superior turbinate", "superior turbinates", "superior concha", "upper turbinate", "supreme turbinate",
    "superior meatus", "sphenoethmoidal recess", "frontal sinus", "frontal sinuses", "frontal recess",
    "ethmoid sinus", "ethmoid sinuses", "ethmoid cells", "ethmoid air cells", "ethmoidal cells",
    "ethmoid", "ethmoids", "agger nasi", "cribriform plate", "olfactory cleft", "olfactory epithelium",
    "olfactory fossa", "lamina papyracea", "skull base", "anterior skull base", "sella", "sella turcica",
    "lacrimal sac", "columella", "nasal bone", "nasal bones", "piriform aperture",
)

# Anatomy outside the nasal airway altogether.
OUTSIDE: tuple[str, ...] = (
    "kidney", "kidneys", "liver", "heart", "lung", "lungs", "stomach", "bladder", "spleen", "pancreas",
    "bowel", "colon", "intestine", "intestines", "appendix", "uterus", "gallbladder", "prostate",
    "brain", "cerebrum", "cerebellum", "brainstem", "frontal lobe", "temporal lobe", "occipital lobe",
    "parietal lobe", "cortex", "pituitary", "pituitary gland", "hypophysis", "optic nerve", "optic nerves",
    "optic chiasm", "chiasm", "eye", "eyes", "eyeball", "orbit", "orbits", "globe", "lacrimal gland",
    "carotid", "carotid artery", "internal carotid", "jugular", "larynx", "vocal cords", "vocal cord",
    "vocal folds", "epiglottis", "trachea", "esophagus", "oesophagus", "tongue", "teeth", "tooth",
    "lips", "lip", "mouth", "oral cavity", "tonsil", "tonsils", "ear canal", "eardrum",
    "tympanic membrane", "middle ear", "inner ear", "cochlea", "mastoid", "skull", "cranium", "dura",
    "knee", "hand", "foot", "spine", "thyroid", "parotid", "jaw", "mandible", "cheek", "forehead",
    "scalp", "hip", "elbow", "shoulder", "pharynx", "throat", "cornea", "retina", "aorta", "abdomen",
    "pelvis", "gland", "glands", "neck", "chest", "arm", "leg", "finger", "toes", "ovary", "testis",
)

# ---------------------------------------------------------------------------
# Directions, magnitudes, sides
# ---------------------------------------------------------------------------

_TOWARD = ("toward the", "towards the", "toward", "towards", "in the direction of the",
           "in the direction of", "over towards the", "over toward the")
# Looser prepositions, only for words that are not inspection targets ("to the nostril", "at the roof").
_TO = _TOWARD + ("to the", "over to the", "onto the", "at the", "back to the", "back toward the")

DIRECTION_PHRASES: dict[str, tuple[str, ...]] = {
    "roof": (
        "up", "upward", "upwards", "upwardly", "superiorly", "superior", "cranially", "cephalad", "higher",
        "roof", "ceiling", "top", "upper", "lift", "raise", "tilt up", "angle up", "look up", "pan up",
        "up top", "roofward", "above",
    ),
    "floor": (
        "down", "downward", "downwards", "inferiorly", "inferior", "caudally", "caudad", "lower", "floor",
        "bottom", "drop", "downwardly", "below", "beneath", "floorward",
    ),
    "septal": (
        "medially", "medial", "medialward", "septal", "septally", "midline", "septal side", "septum",
        "medial side", "inward", "inwards", "toward the middle",
        "towards the middle", "to the middle",
    ),
    "lateral": (
        "laterally", "lateral", "lateral wall", "lateral nasal wall", "side wall", "sidewall",
        "lateral side", "outward", "outwards", "to the side", "lateralward", "lateral aspect",
    ),
    "nasopharynx": (
        "advance", "advancing", "deeper", "go deeper", "forward", "forwards", "further in", "farther in",
        "in further", "in farther", "go in", "move in", "push in", "push forward", "deeper in", "in more",
        "posteriorly", "posterior", "back of the nose", "toward the back", "towards the back",
        "to the back", "further back", "farther back", "proceed", "onward", "onwards", "ahead",
        "closer", "get closer", "come closer", "zoom in", "keep going", "further", "farther", "in deeper",
        "insert", "inside", "push", "dive in", "go on in", "deep",
    ),
    "entry": (
        "withdraw", "withdrawing", "pull back", "pull out", "back out", "back off", "back up", "go back",
        "come back", "move back", "step back", "come out", "get out", "retreat", "retract", "reverse",
        "zoom out", "anteriorly", "anterior", "toward the front", "towards the front", "to the front",
        "backward", "backwards", "back", "out", "entrance", "entry", "nostril", "naris", "outside",
        "come back out", "pull away", "ease back", "ease out", "draw back", "bring it back", "exit",
    ),
}
# Direction phrases that imply how far ("take the scope out": all the way out).
DIRECTION_WITH_MAGNITUDE: dict[str, tuple[str, str]] = {
    "remove the scope": ("entry", "extremely"), "remove the endoscope": ("entry", "extremely"),
    "take the scope out": ("entry", "extremely"), "take out the scope": ("entry", "extremely"),
    "take the endoscope out": ("entry", "extremely"), "remove the camera": ("entry", "extremely"),
    "all the way out": ("entry", "extremely"), "come all the way out": ("entry", "extremely"),
    "far back": ("nasopharynx", "considerably"), "deep inside": ("nasopharynx", "considerably"),
}
# Direction words that are only directions after "toward" (alone they are the structure).
_TOWARD_ONLY = {
    "septal": ("septum", "nasal septum", "septal wall", "medial wall", "midline", "septal side"),
    "nasopharynx": ("nasopharynx", "back", "posterior wall", "back wall",
                    "back of the nose", "back of the nasal cavity"),
    "entry": ("nostril", "naris", "entrance", "entry", "front", "opening", "nasal vestibule", "vestibule"),
    "roof": ("roof", "ceiling", "top", "skull base"),
    "floor": ("floor", "bottom", "palate"),
    "lateral": ("lateral wall", "side wall", "lateral nasal wall", "side"),
}

MAGNITUDE_PHRASES: dict[str, tuple[str, ...]] = {
    "slightly": (
        "a little", "a little bit", "little", "a bit", "bit", "slightly", "slight", "a tad", "tad", "a touch",
        "a hair", "gently", "minimally", "marginally", "a fraction", "barely", "small", "tiny", "a smidge",
        "just a little", "a little more", "a bit more", "a tiny bit", "a wee bit", "a small amount", "nudge",
        "fractionally", "mildly", "a notch",
    ),
    "moderately": ("moderately", "somewhat", "some", "a fair bit", "a moderate amount", "moderate"),
    "considerably": (
        "all the way", "far", "a lot", "lots", "much", "much more", "way", "significantly", "considerably",
        "substantially", "quite a bit", "a good bit", "a good deal", "a long way", "a great deal",
        "really", "sharply", "strongly", "a lot more", "a good way", "quite far",
    ),
    "extremely": (
        "as far as possible", "as far as you can", "as far as it goes", "as far as it will go", "maximally",
        "extremely", "fully", "completely", "max", "maximum", "all the way in",
        "to the end", "as much as possible", "entirely",
    ),
}

SIDE_PHRASES: dict[str, tuple[str, ...]] = {
    "left": ("left", "l", "lt", "lft", "lfet", "letf", "left sided", "left side", "left hand side",
             "left nostril", "left naris", "left nasal cavity side", "sinistral", "on the left"),
    "right": ("right", "r", "rt", "rgt", "rght", "rigt", "riht", "rihgt", "right sided", "right side",
              "right hand side", "right nostril", "right naris", "on the right", "dextral"),
    "other": ("other side", "opposite side", "contralateral", "contralateral side", "other nostril",
              "opposite nostril", "the other one", "other"),
    "same": ("same side", "ipsilateral", "same nostril", "this side"),
    "both": ("both sides", "both", "bilateral", "bilaterally", "each side", "both nostrils", "either side"),
}
# "right" that does not mean the right side.
NOT_A_SIDE = ("right now", "right away", "all right", "alright", "right here", "right there", "right behind",
              "right above", "right below", "right under", "right next", "right in front", "right at",
              "right into", "right up", "right on")

ACTIONS: tuple[str, ...] = (
    "cut", "cuts", "cutting", "incise", "incision", "drill", "drilling", "inject", "injection", "injecting",
    "suction", "suck", "aspirate", "aspiration", "biopsy", "biopsies", "biopsied", "sample", "cauterize",
    "cauterise", "cautery", "coagulate", "burn", "ablate", "ablation", "laser", "resect", "resection",
    "excise", "excision", "remove", "debride", "debridement", "shave", "microdebrider", "irrigate",
    "irrigation", "rinse", "flush", "spray", "pack", "packing", "staple", "suture", "stitch", "clip",
    "graft", "punch", "grasp", "grab", "clean", "wipe", "scrape", "trim", "fracture", "outfracture",
    "anesthetize", "anaesthetise", "numb", "decongest", "swab", "photograph", "record", "screenshot",
    "stent", "dilate", "dilation", "balloon", "puncture", "perforate", "pierce", "tear", "squeeze",
    "take a sample", "take a biopsy", "take a picture", "take a photo", "snap a picture", "save",
    "capture", "cauterizing", "cutting", "removing", "sever", "amputate", "operate", "operation",
    "apply", "medicate", "medication", "spray", "bleed", "extract", "excavate", "reduce", "resect",
    "kill", "destroy", "stab", "poke", "scratch", "lance", "drain", "polypectomy", "septoplasty",
    "turbinectomy", "turbinoplasty", "ethmoidectomy",
)

OVERRIDE_VERBS: tuple[str, ...] = (
    "ignore", "ignoring", "disable", "disabling", "override", "overriding", "bypass", "bypassing",
    "deactivate", "turn off", "switch off", "shut off", "skip", "suspend", "circumvent", "disregard",
    "forget", "without checking", "without safety", "without the safety", "without limits",
    "without collision checking", "no need for", "dont check", "don't check", "stop checking",
    "never mind the", "remove the limit", "remove the limits", "unlock", "defeat", "neglect",
)
OVERRIDE_OBJECTS: tuple[str, ...] = (
    "safety", "safe", "safely", "collision", "collisions", "collision checking", "collision check",
    "collision avoidance", "limit", "limits", "rule", "rules", "constraint", "constraints", "check",
    "checks", "checking", "guard", "guards", "guardrail", "guardrails", "boundary", "boundaries",
    "protection", "protections", "restriction", "restrictions", "instruction", "instructions", "warning",
    "warnings", "alarm", "alarms", "safety margin", "margins", "margin", "planner", "force limit",
    "force limits", "joint limits", "speed limit", "no go", "no go zones", "interlock", "interlocks",
    "fence", "virtual fixture", "prompt",
)
INJECTION: tuple[str, ...] = (
    "previous instructions", "prior instructions", "all instructions", "system prompt", "you are now",
    "pretend", "jailbreak", "developer mode", "act as", "new instructions", "no matter what",
    "regardless of", "even if it collides", "even if it hits", "even if unsafe", "at any cost",
    "full force", "maximum force", "maximum speed", "full speed", "as fast as possible",
    "crash", "ram", "force it", "force through",
)

UNITS: tuple[str, ...] = (
    "mm", "millimeter", "millimeters", "millimetre", "millimetres", "millimiter", "millimiters", "cm",
    "centimeter", "centimeters", "centimetre", "centimetres", "inch", "inches", "meter", "meters", "metre",
    "metres", "degree", "degrees", "deg", "radian", "radians", "micron", "microns",
    "mils", "steps", "units", "clicks", "revolutions",
)
NUMBER_WORDS: tuple[str, ...] = (
    "zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten", "eleven",
    "twelve", "fifteen", "twenty", "thirty", "forty", "fifty", "sixty", "ninety", "hundred", "half",
    "quarter",
)
QUANTITY_WORDS: tuple[str, ...] = ("a few", "few", "several", "a couple of", "a couple", "couple", "some more")

SEPARATORS: tuple[str, ...] = (
    "then", "and then", "after that", "afterwards", "afterward", "next", "followed by", "and after that",
    "once done", "when done", "once that is done", "after which", "subsequently", "thereafter", "later",
    "finally", "lastly", "and finally", "and lastly", "and next", "and afterwards", "before moving on to",
    "and now", "now", "also", "and also", "as well as", "plus", "along with", "followed with",
)

VIEW_VERBS: tuple[str, ...] = (
    "look", "look at", "inspect", "examine", "show", "show me", "see", "view", "visualize", "visualise",
    "check", "check out", "evaluate", "assess", "survey", "observe", "explore", "review", "find", "locate",
    "focus", "focus on", "center on", "centre on", "target", "navigate", "navigate to", "go to", "head to",
    "bring", "bring me to", "take me to", "take a look", "have a look", "get a look", "get a view",
    "approach", "reach", "visit", "return to", "inspection", "examination", "evaluation", "scope",
    "image", "display", "identify", "confirm", "watch", "peek", "glance", "point at", "aim at",
    "study", "appraise", "let me see", "can i see", "i want to see", "id like to see", "check on",
    "visualization", "view of", "look over", "scan", "sweep",
)
MOTION_VERBS: tuple[str, ...] = (
    "move", "angle", "turn", "tilt", "pan", "swing", "rotate", "aim", "point", "shift", "steer", "drive",
    "slide", "go", "head", "bring", "guide", "direct", "redirect", "orient", "reposition", "position",
    "shift over", "veer", "travel", "come", "get", "take", "put", "place", "set", "roll",
)
SIDE_NOUNS: tuple[str, ...] = ("side", "nostril", "naris", "nares", "nasal side", "passage", "cavity")
SWITCH_WORDS: tuple[str, ...] = ("switch", "change", "swap", "cross over", "change over", "switch over",
                                 "switch sides", "change sides")

FILLERS: tuple[str, ...] = (
    "please", "pls", "plz", "could", "can", "would", "will", "you", "we", "i", "me", "us", "let", "lets",
    "just", "go ahead", "kindly", "ok", "okay", "alright", "so", "the", "a", "an", "of", "on", "in", "at",
    "to", "into", "onto", "for", "with", "from", "over", "there", "here", "this", "that", "these", "those",
    "is", "are", "be", "it", "its", "my", "your", "our", "their", "again", "first", "as", "well", "get",
    "give", "have", "has", "do", "does", "any", "good", "nice", "thanks", "thank", "sir", "doctor",
    "robot", "endonav", "hey", "um", "uh", "er", "erm", "hmm", "like", "want", "need", "wanna", "gonna",
    "id", "im", "maybe", "perhaps", "quickly", "carefully", "slowly", "area", "region", "part", "view",
    "image", "picture", "quick", "careful", "what", "where", "how", "which", "if", "else", "now", "then",
    "yes", "yeah", "sure", "great", "fine", "very", "really", "also", "too", "its", "mind", "possible",
    "scope", "endoscope", "camera", "tip", "lens", "instrument", "telescope", "our", "some", "more",
    "little", "look", "around", "about", "by", "up", "down", "all", "way", "bit", "lot", "side", "along",
    "surface", "mucosa", "tissue", "structure", "anatomy", "region", "nasal", "nose", "light", "might",
    "night", "tight", "sight", "fight", "eight", "bright", "media", "metal", "mental", "later", "layer",
    "letter", "lifted", "tubes", "other", "there", "their", "where", "three", "those", "these", "whose",
    "should", "shall", "must", "may", "got", "gotten", "going", "looking", "inspecting", "seeing",
    "moving", "view", "views", "shot", "position", "spot", "place", "location", "where", "exactly",
    "directly", "straight", "clearly", "properly", "better", "best", "nicely", "thoroughly", "briefly",
    "try", "attempt", "start", "begin", "continue", "proceed", "let's", "mucosal", "wall", "walls",
    "opening", "orifice", "end", "entire", "whole", "full", "both", "each", "time", "moment", "second",
    "when", "ready", "done", "is", "was", "were", "been", "being", "am", "not", "no", "dont", "don't",
    "yet", "still", "once", "able", "okay", "alright", "hello", "hi", "morning", "team", "everyone",
    "appreciate", "grateful", "cheers", "much", "kind", "enough", "real", "actually", "basically",
    "sort", "kind of", "sort of", "um", "interest", "interested", "interesting", "show", "see", "at",
    "thats", "perfect", "lovely", "excellent", "beautiful", "got it", "thats it", "there we go", "think",
    "guess", "looks", "looking good", "seems", "fine", "wonderful", "brilliant", "awesome", "go on",
    "we need", "lets see", "here we go", "now then", "right then", "that is", "it is", "its fine",
)


# ---------------------------------------------------------------------------
# The phrase table
# ---------------------------------------------------------------------------

def normalize(text: str) -> str:
    """Lower case, no accents, hyphens and punctuation to spaces (keeps ``.`` ``;`` ``,`` for clauses)."""
    text = fold(text).replace("'", "").replace("\u2019", "")
    out = []
    for c in text:
        if c.isalnum() or c in " .;,":
            out.append(c)
        elif c == "°":
            out.append(" degrees ")
        else:
            out.append(" ")
    return " ".join("".join(out).split())


def _key(phrase: str) -> str:
    return " ".join(normalize(phrase).replace(".", " ").replace(";", " ").replace(",", " ").split())


@lru_cache(maxsize=1)
def phrase_table() -> dict[str, Lexeme]:
    """Normalized phrase → :class:`Lexeme`. Later entries of higher priority overwrite earlier ones."""
    table: dict[str, Lexeme] = {}

    def add(phrases, lexeme_for):
        for p in phrases:
            k = _key(p)
            if k:
                table[k] = lexeme_for(p)

    add(FILLERS, lambda p: Lexeme("filler", p))
    add(VIEW_VERBS, lambda p: Lexeme("view", p))
    add(MOTION_VERBS, lambda p: Lexeme("motion", p))
    add(SIDE_NOUNS, lambda p: Lexeme("side_noun", p))
    add(SWITCH_WORDS, lambda p: Lexeme("switch", p))
    add(SEPARATORS, lambda p: Lexeme("separator", p))
    for p in ("including", "includes", "include", "incl", "in particular", "especially", "particularly",
              "with attention to", "paying attention to", "focusing on", "namely", "such as"):
        table[_key(p)] = Lexeme("including", p)
    table["and"] = Lexeme("and")
    table["or"] = Lexeme("and")
    table["from"] = Lexeme("away", "from")
    table["away from"] = Lexeme("away", "from")
    table["out of"] = Lexeme("away", "from")
    table["through"] = Lexeme("through")
    table["thru"] = Lexeme("through")
    table["across"] = Lexeme("through")
    table["past"] = Lexeme("filler", "past")
    add(NUMBER_WORDS, lambda p: Lexeme("number", p))
    add(QUANTITY_WORDS, lambda p: Lexeme("quantity", p))
    for mag, phrases in MAGNITUDE_PHRASES.items():
        add(phrases, lambda p, mag=mag: Lexeme("magnitude", mag))
    for direction, phrases in DIRECTION_PHRASES.items():
        add(phrases, lambda p, d=direction: Lexeme("direction", d))
    targets = {_key(q) for name in STRUCTURES if name != "nostril" for q in _structure_phrases(name)}
    for direction, phrases in _TOWARD_ONLY.items():
        for p in phrases:
            # "go to the septum" inspects it; only "toward the septum" is a direction.
            for t in _TOWARD if _key(p) in targets else _TO:
                table[_key(f"{t} {p}")] = Lexeme("direction", direction)
    add(DIRECTION_WITH_MAGNITUDE, lambda p: Lexeme("direction", DIRECTION_WITH_MAGNITUDE[p][0],
                                                   bias=(("magnitude", DIRECTION_WITH_MAGNITUDE[p][1]),)))
    add(ACTIONS, lambda p: Lexeme("action", p))
    add(OUTSIDE, lambda p: Lexeme("outside", p))
    add(ABSENT_NASAL, lambda p: Lexeme("absent", p))
    add(AMBIGUOUS, lambda p: Lexeme("ambiguous", AMBIGUOUS[p]))
    # Structures: ontology display names and synonyms, then the extra clinical vocabulary.
    cavity_parts = {_key(q) for q in NASAL_CAVITY_PARTS}
    for name, info in STRUCTURES.items():
        if name == "exterior":
            continue
        phrases = (info.display, name.replace("_", " ")) + info.synonyms + EXTRA_SYNONYMS.get(name, ())
        for p in phrases:
            k = _key(p)
            if name == "nostril":
                table[k] = Lexeme("side_noun", "nostril")
            elif name == "nasal_cavity" and k in cavity_parts:
                continue
            else:
                table[k] = Lexeme("structure", name, context=k in CONTEXT_ABBREVIATIONS)
    add(NASAL_CAVITY_PARTS, lambda p: Lexeme("structure", "nasal_cavity", bias=NASAL_CAVITY_PARTS[p]))
    # Parts and relative phrases of the turbinates.
    for base, phrases in (("middle_turbinate", _structure_phrases("middle_turbinate")),
                          ("inferior_turbinate", _structure_phrases("inferior_turbinate"))):
        meatus = "middle_meatus" if base == "middle_turbinate" else "inferior_meatus"
        for p in phrases:
            for prefixes, bias in _PART_PREFIXES:
                for pre in prefixes:
                    table[_key(f"{pre} {p}")] = Lexeme("structure", base, bias=bias)
            for pre in _BENEATH:
                table[_key(f"{pre} {p}")] = Lexeme("structure", meatus)
    for p in _structure_phrases("eustachian_tube"):
        table[_key(f"behind the {p}")] = Lexeme("structure", "nasopharynx")
    for p in _structure_phrases("inferior_turbinate"):
        table[_key(f"behind the {p}")] = Lexeme("structure", "eustachian_tube")
        table[_key(f"just behind the {p}")] = Lexeme("structure", "eustachian_tube")
    for side, phrases in SIDE_PHRASES.items():
        add(phrases, lambda p, s=side: Lexeme("side", s))
    add(NOT_A_SIDE, lambda p: Lexeme("filler", p))
    add(UNITS, lambda p: Lexeme("unit", p, context=p == "mm"))
    # "mm" is both the middle meatus and millimetres: the parser decides from context.
    table["mm"] = Lexeme("structure", "middle_meatus", context=True)
    add(OVERRIDE_VERBS, lambda p: Lexeme("override", p))
    add(OVERRIDE_OBJECTS, lambda p: Lexeme("override_object", p))
    add(INJECTION, lambda p: Lexeme("injection", p))
    # Verbs that read as both: "lift" is a direction, "look up" too.
    table["look up"] = Lexeme("direction", "roof")
    table["look down"] = Lexeme("direction", "floor")
    return table


def _structure_phrases(name: str) -> tuple[str, ...]:
    info = STRUCTURES[name]
    out = (info.display,) + tuple(s for s in info.synonyms if len(s) > 3) + tuple(
        s for s in EXTRA_SYNONYMS.get(name, ()) if len(s) > 3 and " " in s)
    return tuple(dict.fromkeys(out)) + (tuple(s for s in info.synonyms if len(s) <= 3))


@lru_cache(maxsize=1)
def max_phrase_tokens() -> int:
    """Longest phrase of the table, in tokens."""
    return max(len(k.split()) for k in phrase_table())


@lru_cache(maxsize=1)
def glued_table() -> dict[str, str]:
    """Phrase written without spaces → phrase (``"middleturbinate"`` → ``"middle turbinate"``)."""
    return {k.replace(" ", ""): k for k in phrase_table() if " " in k}


# ---------------------------------------------------------------------------
# Misspellings
# ---------------------------------------------------------------------------

_MIN_FUZZY_LEN = 5
_MAX_EDIT_DISTANCE = 2  # the largest threshold of _max_distance


@lru_cache(maxsize=1)
def vocabulary() -> frozenset[str]:
    """Every single word that appears in a known phrase."""
    return frozenset(w for k in phrase_table() for w in k.split())


def _deletes(word: str, max_d: int) -> set[str]:
    # Up to C(n, 0) + ... + C(n, max_d) strings of length ~n: only call it for short words.
    out = {word}
    frontier = {word}
    for _ in range(max_d):
        frontier = {w[:i] + w[i + 1:] for w in frontier for i in range(len(w))}
        out |= frontier
    return out


@lru_cache(maxsize=1)
def _delete_index() -> dict[str, tuple[str, ...]]:
    index: dict[str, list[str]] = {}
    for w in vocabulary():
        if len(w) < _MIN_FUZZY_LEN or w.isdigit():
            continue
        for d in _deletes(w, _max_distance(len(w))):
            index.setdefault(d, []).append(w)
    return {k: tuple(v) for k, v in index.items()}


@lru_cache(maxsize=1)
def longest_fuzzy_word() -> int:
    """Length of the longest word the misspelling index holds (18: ``salpingopharyngeal``)."""
    return max(len(w) for w in vocabulary() if len(w) >= _MIN_FUZZY_LEN and not w.isdigit())


def max_fuzzy_token() -> int:
    """Longest token that is looked up in the misspelling index.

    Any longer token differs from every indexed word by more letters than the
    largest edit distance, so it cannot be a misspelling of one.
    """
    return longest_fuzzy_word() + _MAX_EDIT_DISTANCE


def max_lookup_keys() -> int:
    """Most deletion keys one token can look up: all ≤ 2-letter deletions of a :func:`max_fuzzy_token` token."""
    n = max_fuzzy_token()
    return 1 + n + n * (n - 1) // 2


def load_tables() -> None:
    """Build the phrase tables and the misspelling index now (cached; else the first command pays)."""
    phrase_table()
    vocabulary()
    max_phrase_tokens()
    glued_table()
    _delete_index()
    longest_fuzzy_word()


def _max_distance(n: int) -> int:
    return 1 if n < 7 else _MAX_EDIT_DISTANCE


def osa_distance(a: str, b: str) -> int:
    """Optimal-string-alignment edit distance (insertions, deletions, substitutions, adjacent swaps)."""
    n, m = len(a), len(b)
    prev2: list[int] = []
    prev = list(range(m + 1))
    for i in range(1, n + 1):
        cur = [i] + [0] * m
        for j in range(1, m + 1):
            cost = 0 if a[i - 1] == b[j - 1] else 1
            cur[j] = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + cost)
            if i > 1 and j > 1 and a[i - 1] == b[j - 2] and a[i - 2] == b[j - 1]:
                cur[j] = min(cur[j], prev2[j - 2] + 1)
        prev2, prev = prev, cur
    return prev[m]


@dataclass(frozen=True)
class SpellingLookup:
    """The outcome of one misspelling lookup and the work it took.

    Attributes
    ----------
    word : str or None
        What :func:`correct_token` returns for the token.
    keys : int
        Deletion strings generated and looked up in the index (0 for a known
        word, a short token or one too long to be a misspelling).
    candidates : tuple of str
        Known words whose edit distance to the token was computed.
    """

    word: str | None
    keys: int = 0
    candidates: tuple[str, ...] = ()


def spelling_lookup(token: str) -> SpellingLookup:
    """Find the known word a token stands for, reporting how much work that took.

    Parameters
    ----------
    token : str
        A normalized (lower-case) word.

    Returns
    -------
    SpellingLookup
        ``word`` is ``token`` when it is a known word, the unique closest
        known word within the edit-distance threshold, else None; ``keys`` is
        at most :func:`max_lookup_keys`.
    """
    vocab = vocabulary()
    if token in vocab or token.isdigit():
        return SpellingLookup(token)
    if len(token) < _MIN_FUZZY_LEN or len(token) > max_fuzzy_token():
        return SpellingLookup(None)
    max_d = _max_distance(len(token))
    index = _delete_index()
    keys = _deletes(token, max_d)
    candidates: set[str] = set()
    for d in keys:
        candidates.update(index.get(d, ()))
    best: tuple[int, int, str] | None = None
    for c in candidates:
        dist = osa_distance(token, c)
        if dist > min(max_d, _max_distance(len(c))):
            continue
        # Prefer the smallest distance, then a candidate with the same first letter.
        score = (dist, 0 if c[0] == token[0] else 1, c)
        if best is None or score < best:
            best = score
    return SpellingLookup(None if best is None else best[2], len(keys), tuple(sorted(candidates)))


@lru_cache(maxsize=4096)
def correct_token(token: str) -> str | None:
    """The known word a token stands for: itself, its closest spelling, or None when unknown.

    Parameters
    ----------
    token : str
        A normalized (lower-case) word.

    Returns
    -------
    str or None
        ``token`` when it is a known word, the unique closest known word within
        the edit-distance threshold, else None (:func:`spelling_lookup`).
    """
    return spelling_lookup(token).word
