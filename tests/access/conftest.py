"""Access-kernel fixtures: the planning tests' synthetic tube nose, shared."""

from __future__ import annotations

from tests.planning.conftest import D_MIN, scope0, tube  # noqa: F401  (fixtures re-used as they are)
