"""Example missions shipped as package data (``slung/io/missions/*.toml``).

>>> "rest_to_rest" in list_examples()
True
"""

from __future__ import annotations

from importlib import resources

from dynamics.errors import MissionError

__all__ = ["list_examples", "example_path", "example_text", "load_example"]


def _files():
    return resources.files("slung.io").joinpath("missions")


def list_examples() -> list[str]:
    """Names of the bundled example missions (sorted)."""
    return sorted(p.name[:-5] for p in _files().iterdir() if p.name.endswith(".toml"))


def _entry(name: str):
    names = list_examples()
    if not isinstance(name, str) or name not in names:
        raise MissionError(f"unknown example {name!r}; allowed: {', '.join(names)}")
    return _files().joinpath(f"{name}.toml")


def example_path(name: str) -> str:
    """Filesystem path of example ``name`` (the package is installed as files)."""
    return str(_entry(name))


def example_text(name: str) -> str:
    """TOML text of example ``name``."""
    return _entry(name).read_text(encoding="utf-8")


def load_example(name: str):
    """The example as a validated :class:`planner.mission.Mission` (named ``name``)."""
    from .mission_toml import mission_from_toml_string

    return mission_from_toml_string(example_text(name), source=f"example {name}", name=name)
