"""A flight companion for self-organising drone swarms."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("swarm-companion")
except PackageNotFoundError:  # a checkout that is not installed
    __version__ = "unknown (not installed)"
