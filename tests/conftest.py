"""Test configuration.

``--x64`` (or ``JAXTOSS_X64=1``) runs the whole suite with ``jax_enable_x64``. Tests that need
float64 for a reference comparison switch it on locally with ``jax.enable_x64(True)``.
MuJoCo's GL backend is chosen when mujoco is first imported, by whichever test comes first, so
it is set here: ``MUJOCO_GL=egl`` (headless; Mesa's EGL on the CPU machines) unless set.
Each test module's compiled programs are freed when it ends (``jax.clear_caches``): the suite
compiles hundreds of large programs (the MJX plants, the vmapped planner) in one process.
"""

import gc
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402
import pytest  # noqa: E402


def pytest_addoption(parser):
    parser.addoption("--x64", action="store_true", help="run everything in float64")


def pytest_configure(config):
    if config.getoption("--x64") or os.environ.get("JAXTOSS_X64") == "1":
        jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Free the module's compiled programs (and what holds them) when it ends."""
    yield
    jax.clear_caches()
    gc.collect()


@pytest.fixture
def x64():
    """Run one test in float64."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="session")
def solver_only_workspace():
    """The tossable workspace of the solver's labels alone
    (``assets/tossable_workspace_solver_only.npz``, the default before 2026-12-22). Physics
    tests whose episodes were measured on it pin it (the shipped model of decisive labels
    picks other intercepts; docs/workspace.md)."""
    from jaxtoss.planning.workspace_model import TossableWorkspace
    from jaxtoss.resources import asset_path

    return TossableWorkspace.load(asset_path("tossable_workspace_solver_only.npz"))
