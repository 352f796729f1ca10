"""endonav: language-directed robotic nasal endoscopy.

The pipeline stages are sub-packages, in order: ``anatomy`` (label volume,
meshes, phantom), ``scene`` (ellipsoid frames, scene graph, descriptions),
``command`` (text or speech to a validated objective), ``endoscope`` and
``camera`` (scope model, virtual endoscope), ``viewpoint`` (target pose),
``planning`` (free space, A*, orientations, safety check), ``robot`` and
``sim`` (IK, timing, simulated execution with a safety monitor), ``exam`` and
``evaluation`` (three-pass examination, coverage, reports), ``web`` (viewer).

Frames: every position is in millimetres in the patient's RAS frame
(+x right, +y anterior, +z superior), called ``world``.
"""

__version__ = "0.1.0"
