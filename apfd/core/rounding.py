"""The one rounding for reports: JSON summaries of runs, replays and metrics."""

from __future__ import annotations

import math
from typing import Any


def rounded(x: Any, nd: int = 3) -> Any:
    """A float rounded to ``nd`` decimals, None for inf or NaN (JSON has neither); anything
    else (ints, None, strings) as it is."""
    if isinstance(x, float):
        return round(x, nd) if math.isfinite(x) else None
    return x
