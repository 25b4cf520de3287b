"""Locations of the files shipped with jaxtoss (``assets/`` and ``configs/``).

Both folders are installed as the packages ``jaxtoss.assets`` and ``jaxtoss.configs`` (see
``pyproject.toml``), so these paths work from a checkout, an editable install and a wheel.
"""

from __future__ import annotations

import importlib.resources
import pathlib
from collections.abc import Sequence

import numpy as np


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


def read_npz(path, keys: Sequence[str], what: str) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of an ``.npz`` file (the loaders of the shipped models use it);
    errors name the file (as "<what> file '<path>'") and say what is wrong.

    Raises:
      FileNotFoundError: no such file.
      ValueError: not a readable ``.npz`` or a key is missing.
    """
    path = pathlib.Path(path)
    name = str(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} file {name!r} not found")
    try:
        with np.load(path, allow_pickle=False) as f:
            missing = [k for k in keys if k not in f.files]
            if missing:
                raise ValueError(f"{what} file {name!r}: missing key(s) {missing} "
                                 f"(has {sorted(f.files)})")
            return {k: np.asarray(f[k]) for k in keys}
    except ValueError as err:
        if name in str(err):
            raise
        raise ValueError(f"{what} file {name!r}: not a readable .npz ({err})") from err
    except (OSError, EOFError) as err:
        raise ValueError(f"{what} file {name!r}: not a readable .npz ({err})") from err
