"""What every app and benchmark of ``experiments/`` repeats, once.

Apps stay thin: the logic a user would want from Python lives in the library; this module only
holds the glue of running an experiment (precision switch, the object and its eta, device and
git facts for the records, timing, saving figures and copying them into ``docs/``).
"""

from __future__ import annotations

import pathlib
import shutil
import statistics
import subprocess
import time

import jax

ROOT = pathlib.Path(__file__).resolve().parents[1]


def use_x64(flag: bool) -> None:
    """Run in float64 when ``flag`` (before any array is made)."""
    if flag:
        jax.config.update("jax_enable_x64", True)


def device_name() -> str:
    """``"<kind> (<platform>)"`` of the default device, e.g. ``"NVIDIA H100 80GB HBM3 (gpu)"``."""
    dev = jax.devices()[0]
    return f"{dev.device_kind} ({dev.platform})"


def git_state(root: pathlib.Path = ROOT) -> str:
    """Short commit of the checkout, with ``+dirty`` when files differ from it."""
    def git(*args):
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True,
                              text=True).stdout.strip()

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def toss_object(node):
    """The ``TossObject`` of an app's ``object`` config node (a ``jaxtoss.config`` group)."""
    from jaxtoss import config
    from jaxtoss.flight.objects import TossObject

    return config.build(TossObject, node, where="object")


def timed(fn, *args, repeats: int):
    """``(first_call_s, median_s)``: the first call (compile included), then the median of
    ``repeats`` further calls, each waited for with ``jax.block_until_ready``."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t0)
    return first, float(statistics.median(runs))


def save_figure(fig, path: pathlib.Path, copy_to=None, dpi: int = 120) -> pathlib.Path:
    """Write ``fig`` as PNG to ``path`` (closing it) and copy it into ``copy_to`` (a folder,
    relative to the repository root unless absolute) when given."""
    import matplotlib.pyplot as plt

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    if copy_to:
        dest = pathlib.Path(copy_to)
        dest = dest if dest.is_absolute() else ROOT / dest
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, dest / path.name)
    return path
