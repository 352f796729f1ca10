"""Reading the JSON files users hand to endonav, with the one-line errors the CLI shows."""

from __future__ import annotations

import json
from pathlib import Path

from endonav.errors import EndoNavError


def read_json(path, what: str):
    """Parse a JSON file, or raise ``EndoNavError`` naming ``what`` it was meant to be.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file holds, for the message: ``"plan file"``, ``"calibration file"``.
    """
    path = Path(path)
    if not path.is_file():
        raise EndoNavError(f"{what} {path} does not exist")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise EndoNavError(f"{what} {path} is not valid JSON ({exc.msg}, line {exc.lineno})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise EndoNavError(f"cannot read {what} {path}: {exc}") from None
