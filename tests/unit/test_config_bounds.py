"""Every number of the config has the finite range the "Bounds" table documents.

The table is read from docs/configuration.md itself, so the documentation and the models cannot
drift apart; the property test mutates the default config at random and checks that
``parse_config`` either returns a config inside those bounds or a ``ConfigError`` of one
line per problem, each naming its key — never any other exception.
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path
from typing import Any, get_args, get_origin

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from companion.config.load import DEFAULT_CONFIG, parse_config
from companion.config.schema import SwarmConfig
from companion.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

README = Path(__file__).resolve().parents[2] / "docs" / "configuration.md"
ROW = re.compile(r"^\| `([a-z_]+\.[a-z0-9_]+)` \| ([^|]+) \|")
RANGE = re.compile(r"^(-?[\d.]+)(<|≤)x(<|≤)(-?[\d.]+)$")
PART = r'([A-Za-z0-9_-]+|"([^"\\]|\\.)*")'  # a bare or a quoted TOML key
KEY_LINE = re.compile(rf"^{PART}(\.{PART})*: \S")
FREE_FORM = ("zenoh.config", "drone")  # raw tables handed on as they are, not numbers of ours


def readme_bounds() -> dict[str, tuple[float, bool, float]]:
    """``{key: (lo, lo_inclusive, hi)}`` from the README's Bounds table."""
    text = README.read_text(encoding="utf-8").split("**Bounds.**", 1)[1].split("\n\n", 2)[1]
    out: dict[str, tuple[float, bool, float]] = {}
    for line in text.splitlines():
        m = ROW.match(line)
        if m:
            r = RANGE.match(m.group(2).replace(" ", "").replace("−", "-"))
            assert r, f"unreadable range in README: {line}"
            assert r.group(3) == "≤", line
            out[m.group(1)] = (float(r.group(1)), r.group(2) == "≤", float(r.group(4)))
    return out


BOUNDS = readme_bounds()
DEFAULT = tomllib.loads(DEFAULT_CONFIG.read_text(encoding="utf-8"))


def numeric_keys() -> set[str]:
    """Every int, float or vector key of the models (what must have a documented range)."""
    keys = set()
    for section, info in SwarmConfig.model_fields.items():
        model = info.annotation
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            continue
        keys |= {f"{section}.{name}" for name, f in model.model_fields.items()
                 if is_numeric(f.annotation)}
    return keys


def mentions(tp: Any, kind: type) -> bool:
    """``tp`` is ``kind`` or made of it (``float | None``, ``tuple[Annotated[int, …], ...]``)."""
    return tp is kind or any(mentions(a, kind) for a in get_args(tp))


def is_numeric(tp: Any) -> bool:
    return mentions(tp, int) or mentions(tp, float)


def field_type(key: str) -> Any:
    section, name = key.split(".")
    return SwarmConfig.model_fields[section].annotation.model_fields[name].annotation


def leaves(obj: Any, prefix: str = "") -> list[tuple[str, Any]]:
    if isinstance(obj, dict):
        return [kv for k, v in obj.items() for kv in leaves(v, f"{prefix}{k}.")]
    return [(prefix[:-1], obj)]


def within(key: str, value: float) -> bool:
    lo, inclusive, hi = BOUNDS[key]
    return math.isfinite(value) and (value >= lo if inclusive else value > lo) and value <= hi


def assert_inside_bounds(cfg: SwarmConfig) -> None:
    """Every number of ``cfg`` (bar the free-form tables) is finite and in its README range."""
    for key, value in leaves(cfg.model_dump()):
        if key.startswith(FREE_FORM):
            continue
        for item in value if isinstance(value, tuple) else (value,):
            if isinstance(item, int | float) and not isinstance(item, bool):
                assert key in BOUNDS and within(key, item), (key, value)


def assert_one_line_per_key(err: ConfigError) -> None:
    lines = str(err).splitlines()
    assert lines and len(lines) == len(err.problems), lines
    for line in lines:
        assert KEY_LINE.match(line), line


def test_every_number_of_the_config_has_a_documented_range():
    assert set(BOUNDS) == numeric_keys()
    assert_inside_bounds(parse_config(DEFAULT))


def set_key(data: dict[str, Any], dotted: str, value: Any) -> dict[str, Any]:
    section, key = dotted.split(".")
    return {**data, section: {**data.get(section, {}), key: value}}


def beyond(key: str) -> list[float]:
    lo, inclusive, hi = BOUNDS[key]
    below = lo if not inclusive else lo - max(1.0, abs(lo))
    return [below, hi + max(1.0, hi * 1e-3), 1e300, -1e300, math.nan, math.inf]


def as_value(key: str, x: float) -> Any:
    """``x`` as the key takes it: an int for an integer key, in a list for a list key."""
    tp = field_type(key)
    integer = mentions(tp, int) and not mentions(tp, float)
    v = int(x) if integer and math.isfinite(x) else x
    if key == "curve.centre_ned_m":
        return [0.0, v, -5.0]
    return [v] if get_origin(tp) is tuple else v


@pytest.mark.parametrize("key", sorted(BOUNDS))
def test_values_outside_the_range_are_one_line_naming_the_key(key):
    for x in beyond(key):
        with pytest.raises(ConfigError) as info:
            parse_config(set_key(DEFAULT, key, as_value(key, x)))
        assert_one_line_per_key(info.value)
        assert any(line.startswith(f"{key}: ") for line in str(info.value).splitlines()), (
            key, x, str(info.value))


LEAF_KEYS = sorted(k for k, _ in leaves(DEFAULT))
SECTIONS = sorted(DEFAULT)
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, -1.0, 0.0, -0.0, 5e-324]),
    st.integers(min_value=-(2**70), max_value=2**70),
)
values = st.one_of(
    numbers,
    st.booleans(),
    st.none(),
    st.text(max_size=8),
    st.lists(numbers, max_size=5),
    st.lists(st.one_of(numbers, st.text(max_size=3)), min_size=3, max_size=3),
    st.dictionaries(st.text(max_size=4), numbers, max_size=2),
)


@st.composite
def in_range(draw: st.DrawFn) -> tuple[str, Any]:
    """A documented key set to a value inside its range (so that many configs pass)."""
    key = draw(st.sampled_from(sorted(BOUNDS)))
    lo, _, hi = BOUNDS[key]
    x = draw(st.floats(lo, hi, allow_nan=False))
    return key, as_value(key, x)


mutation = st.one_of(
    st.tuples(st.sampled_from([*LEAF_KEYS, *SECTIONS, "curve.typo", "nonsense"]), values),
    in_range(),
)


def mutate(data: dict[str, Any], changes: list[tuple[str, Any]]) -> dict[str, Any]:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for key, value in changes:
        if "." not in key:
            out[key] = value
        elif isinstance(out.get(key.split(".")[0]), dict):
            out = set_key(out, key, value)
    return out


@settings(max_examples=3000, deadline=None)
@given(st.lists(mutation, min_size=1, max_size=4))
def test_mutated_configs_are_either_inside_the_bounds_or_one_line_errors(changes):
    data = mutate(DEFAULT, changes)
    try:
        cfg = parse_config(data)
    except ConfigError as err:
        assert_one_line_per_key(err)
    else:
        assert_inside_bounds(cfg)
