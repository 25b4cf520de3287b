"""Locations of the files shipped with jaxtoss (``assets/`` and ``configs/``).

Both folders are installed as the packages ``jaxtoss.assets`` and ``jaxtoss.configs`` (see
``pyproject.toml``), so these paths work from a checkout, an editable install and a wheel.
"""

from __future__ import annotations

import importlib.resources
import pathlib


def asset_path(name: str) -> pathlib.Path:
    """Path of a file shipped in ``assets/``.

    Raises:
      FileNotFoundError: the file is not shipped; the message names it.
    """
    path = pathlib.Path(str(importlib.resources.files("jaxtoss.assets").joinpath(name)))
    if not path.exists():
        raise FileNotFoundError(f"jaxtoss asset {name!r} not found (looked for {path})")
    return path


def config_dir() -> pathlib.Path:
    """Folder of the shipped Hydra configs."""
    return pathlib.Path(str(importlib.resources.files("jaxtoss.configs")))
