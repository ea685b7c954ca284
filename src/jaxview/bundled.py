"""The scenes and tasks that ship inside the package (``jaxview/data``).

They are package data, found with `importlib.resources`, so a regular
``pip install .`` has them and every command works from any directory:

    >>> jv.load_scene("panel_workspace")          # a bundled name ...
    >>> jv.load_scene("my_lab/scene.yaml")        # ... or a path

Bundled: the scene ``panel_workspace`` (16 planes, 10 targets, the paper's
panel set-up) and the paper's three tasks ``task1``..``task3`` on it. The
repository's ``examples/scenes`` and ``examples/tasks`` link to these files.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

KINDS = ("scenes", "tasks")


def data_dir(kind: str) -> Path:
    """The folder of bundled ``scenes`` or ``tasks``."""
    if kind not in KINDS:
        raise ValueError(f"unknown kind of bundled file {kind!r}; one of {KINDS}")
    return Path(str(resources.files("jaxview") / "data" / kind))


def names(kind: str) -> list[str]:
    """Names of the bundled files of a kind, without ``.yaml``."""
    return sorted(p.stem for p in data_dir(kind).glob("*.yaml"))


def path(kind: str, name: str) -> Path:
    """The file of a bundled scene or task by name (``"task1"``)."""
    p = data_dir(kind) / f"{name}.yaml"
    if not p.is_file():
        raise FileNotFoundError(f"no bundled {kind[:-1]} named {name!r} (have {names(kind)})")
    return p


def resolve(path_or_name: str | Path, kind: str) -> Path:
    """An existing file as given, else a bundled file of that name; otherwise the
    path unchanged (the loader then reports it as not found)."""
    p = Path(path_or_name)
    if p.exists() or p.suffix or len(p.parts) > 1:
        return p
    candidate = data_dir(kind) / f"{p.name}.yaml"
    return candidate if candidate.is_file() else p
