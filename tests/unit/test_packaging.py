"""What the wheel installs: every package, under names that cannot clash, with its data."""

from __future__ import annotations

import tomllib
from pathlib import Path

from companion.config import DEFAULT_CONFIG, load_config

ROOT = Path(__file__).resolve().parents[2]


def _setuptools() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_companion_package_is_installed():
    listed = set(_setuptools()["packages"])
    on_disk = {".".join(p.parent.relative_to(ROOT).parts)
               for p in (ROOT / "companion").rglob("__init__.py")}
    assert on_disk <= listed, f"missing from pyproject packages: {on_disk - listed}"


def test_sitl_installs_as_swarm_sitl_and_bench_not_at_all():
    st = _setuptools()
    assert st["package-dir"] == {"swarm_sitl": "sitl"}
    assert "sitl" not in st["packages"] and not any(p.startswith("bench") for p in st["packages"])
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["sitl"] == "swarm_sitl.__main__:main"


def test_default_config_is_package_data_and_the_checkout_link_points_at_it():
    assert DEFAULT_CONFIG.parent.name == "defaults" and DEFAULT_CONFIG.is_file()
    assert (ROOT / "configs" / "sitl.toml").resolve() == DEFAULT_CONFIG.resolve()
    assert load_config().swarm.name == "sitl"
