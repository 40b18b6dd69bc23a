"""The table ``python -m bench`` prints and the JSON it writes (keys: README, "Performance")."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from bench.measure import Row

DEFAULT_JSON = Path("runs/bench/bench.json")


def print_rows(rows: list[Row]) -> None:
    """The table: part, figure, value, target and whether it is met."""
    wp = max([len(r.part) for r in rows] + [4])
    ww = max([len(r.what) for r in rows] + [6])
    wv = max([len(r.value) for r in rows] + [5])
    print(f"{'part':{wp}}  {'figure':{ww}}  {'value':{wv}}  target")
    for r in rows:
        mark = "" if r.met is None else ("  met" if r.met else "  MISSED")
        print(f"{r.part:{wp}}  {r.what:{ww}}  {r.value:{wv}}  {r.target}{mark}".rstrip())


def _clean(v: Any) -> Any:
    """JSON without NaN (→ null) and with string keys."""
    if isinstance(v, float):
        return None if math.isnan(v) or math.isinf(v) else v
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


def write_json(path: Path, doc: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(doc), indent=2) + "\n", encoding="utf-8")
