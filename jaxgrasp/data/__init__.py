"""The data jaxgrasp ships inside the package: hand models (`hands/`, MJCF)
and meshes (`objects/`, STL). Read through `importlib.resources`, so they are
found wherever the package is installed, never relative to a checkout."""

import importlib.resources
from pathlib import Path


def path(*parts: str) -> Path:
    """The file system path of a shipped file or folder, e.g.
    path("hands", "kanazawa_standin.xml"). The package is installed as files
    (pip installs wheels unpacked), so the resource is a path on disk."""
    return Path(str(importlib.resources.files(__name__).joinpath(*parts)))
