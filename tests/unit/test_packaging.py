"""What the wheel installs: every package, under names that cannot clash, with its data."""

from __future__ import annotations

import re
import sys
from fnmatch import fnmatch
from pathlib import Path

from companion.config.load import DEFAULT_CONFIG, load_config

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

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


def test_every_default_file_is_package_data():
    patterns = _setuptools()["package-data"]["companion.defaults"]
    files = [p.name for p in (ROOT / "companion" / "defaults").iterdir()
             if p.is_file() and p.suffix != ".py"]
    assert "companion@.service" in files
    assert all(any(fnmatch(name, pat) for pat in patterns) for name in files), files


def test_the_runtime_install_has_no_development_tools_and_reads_toml_before_311():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    def names(requirements: list[str]) -> set[str]:
        return {re.split(r"[<>=!~;\[ ]", r, maxsplit=1)[0] for r in requirements}

    runtime, dev = names(project["dependencies"]), names(project["optional-dependencies"]["dev"])
    assert "mavsdk" in runtime and "pytest" in dev and runtime.isdisjoint(dev)
    assert project["requires-python"] == ">=3.10"
    assert 'tomli>=1.1; python_version < "3.11"' in project["dependencies"]


def test_the_console_page_is_package_data():
    assert "companion.console.static" in _setuptools()["packages"]
    patterns = _setuptools()["package-data"]["companion.console.static"]
    static = ROOT / "companion" / "console" / "static"
    files = sorted(p.name for p in static.iterdir())
    assert files == ["console.css", "console.js", "index.html"]
    assert all(any(fnmatch(f, pat) for pat in patterns) for f in files), files
