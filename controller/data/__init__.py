"""Files shipped with the package: the reference orthosis and the default walk (read-only).

The one place in the pure layers that reads a file: its own packaged data, never a user's path.
User files (parameter files, recordings, logs) are read at the edges (controller/runtime/files.py).
"""

from __future__ import annotations

from importlib import resources

DEFAULT_PARAMS_FILE = "orthosis.toml"
DEFAULT_WALK_FILE = "default_walk.csv"


def packaged_text(name: str) -> str:
    """The text of one shipped data file (``controller/data/<name>``)."""
    return resources.files(__name__).joinpath(name).read_text(encoding="utf-8")
