"""``metrics.json`` convention shared by every script.

Keys are flat snake_case; names carry their units (``_m``, ``_px``, ``_ms``,
``_s``, ``_rate``; unitless ratios such as ``_speedup`` are fine). Values are
finite numbers (or strings/bools for labels). NaN/inf are rejected: a metric
that could not be measured must be left out and the reason logged.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, Mapping

_KEY = re.compile(r"^[a-z][a-z0-9_]*$")


def write_metrics(out_dir: str | Path, metrics: Mapping[str, Any], name: str = "metrics.json") -> Path:
    """Validate and write ``metrics`` as JSON into ``out_dir/name``."""
    clean: dict[str, Any] = {}
    for key, value in metrics.items():
        if not _KEY.match(key):
            raise ValueError(f"metric key {key!r} is not flat snake_case")
        if hasattr(value, "item"):
            value = value.item()
        if isinstance(value, bool) or isinstance(value, str):
            clean[key] = value
            continue
        if not isinstance(value, (int, float)):
            raise TypeError(f"metric {key!r} has non-scalar value {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"metric {key!r} is not finite ({value}); leave it out and log why")
        clean[key] = value
    out = Path(out_dir) / name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(clean, indent=2, sort_keys=True) + "\n")
    return out
