"""JSON output of the experiments: metrics and tables as strict JSON (no NaN)."""

from __future__ import annotations

import json
import math
from typing import Any


def json_ready(value: Any) -> Any:
    """A JSON-ready copy: NaN/inf -> None, NumPy scalars -> Python numbers, tuples -> lists."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(value: Any) -> str:
    """Strict JSON text of ``value`` (indented; NaN and infinities written as null)."""
    return json.dumps(json_ready(value), indent=2, allow_nan=False)
