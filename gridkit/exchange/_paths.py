"""Path arguments of the exchange functions (private)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from gridkit.errors import ExchangeError

__all__ = ["as_path"]


def as_path(path: Any, verb: str) -> Path:
    """``Path(path)``, or an ExchangeError naming the type when ``path`` is not a path.

    ``verb`` is the message's opening, e.g. ``"cannot read"``.
    """
    if not isinstance(path, (str, os.PathLike)) or (isinstance(path, str) and not path):
        got = "an empty string" if isinstance(path, str) else type(path).__name__
        raise ExchangeError(f"{verb}: path must be a file path (str or os.PathLike), got {got}")
    return Path(path)
