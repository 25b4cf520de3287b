"""Locations of the files shipped with jaxtoss (``assets/`` and ``configs/``), and the one
``.npz`` reader and writer of the library's models and datasets.

Both folders are installed as the packages ``jaxtoss.assets`` and ``jaxtoss.configs`` (see
``pyproject.toml``), so these paths work from a checkout, an editable install and a wheel.
"""

from __future__ import annotations

import importlib.resources
import os
import pathlib
import zipfile
from collections.abc import Mapping, Sequence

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
    except (OSError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"{what} file {name!r}: not a readable .npz ({err})") from err


def write_npz(path, arrays: Mapping, *, compressed: bool = False) -> pathlib.Path:
    """Write ``arrays`` (name -> array-like) to an ``.npz`` file, atomically: into a temporary
    file beside it, then renamed, so a reader (or a resumed run) never sees half a file.

    Args:
      path: the file; ``.npz`` is appended when it has another suffix.
      arrays: the entries (numpy arrays, scalars or strings; no pickled objects).
      compressed: ``numpy.savez_compressed`` instead of ``numpy.savez``.

    Returns:
      The path written.
    """
    path = pathlib.Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    save = np.savez_compressed if compressed else np.savez
    try:
        with open(tmp, "wb") as f:
            save(f, **{k: np.asarray(v) for k, v in arrays.items()})
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
