"""The package surface: exported names exist, shipped files are found, the apps run."""

import importlib
import subprocess
import sys

import numpy as np
import pytest
from hydra import compose, initialize_config_module

import jaxtoss
from jaxtoss import resources


@pytest.mark.parametrize("module", [jaxtoss, jaxtoss.projectile, jaxtoss.shooting,
                                    jaxtoss.mixture, jaxtoss.throwing_map, jaxtoss.robot,
                                    jaxtoss.qp, jaxtoss.release, jaxtoss.workspace,
                                    jaxtoss.interception])
def test_all_names_exist(module):
    assert module.__all__
    for name in module.__all__:
        assert hasattr(module, name), f"{module.__name__}.__all__ lists missing {name!r}"


def test_shipped_files_are_found():
    assert (resources.config_dir() / "toss.yaml").is_file()
    assert resources.asset_path("dual_arm_scene.xml").is_file()
    with pytest.raises(FileNotFoundError, match="no_such_file.xml"):
        resources.asset_path("no_such_file.xml")


def test_main_job_solves_default_toss_and_accepts_overrides():
    from jaxtoss.__main__ import plan_toss

    with initialize_config_module("jaxtoss.configs", version_base="1.3"):
        cfg = compose("toss", overrides=["landing_position=[1.5,0.2,0.25]", "eta=0.1"])
    out = plan_toss(cfg)
    assert out["eta"] == 0.1
    assert out["landing_error"] < 1e-4
    assert out["speed"] > out["ballistic_speed"]  # drag costs speed
    assert out["two_stage_speed"] >= out["speed"] * (1 - 1e-6)
    np.testing.assert_allclose(np.linalg.norm(out["velocity"]), out["speed"], rtol=1e-6)


def test_dataset_app_writes_and_resumes(tmp_path):
    cmd = [sys.executable, "experiments/make_shooting_dataset.py", "n_positions=64",
           "eta.count=2", f"out_dir={tmp_path}"]
    first = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert "2/2" in first.stdout
    data = np.load(tmp_path / "dataset.npz")
    assert data["velocity"].shape == (2, 64, 3) and data["converged"].all()
    again = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert again.stdout.count("reusing") == 2  # resumed from the per-eta files


def test_submodules_import_only_earlier_stages():
    import ast
    import pathlib

    order = ["projectile", "shooting", "mixture", "throwing_map", "robot", "qp", "release",
             "workspace", "interception"]
    for i, name in enumerate(order):
        mod = importlib.import_module(f"jaxtoss.{name}")
        root = pathlib.Path(mod.__file__)
        files = sorted(root.parent.glob("*.py")) if root.name == "__init__.py" else [root]
        imported = set()
        for path in files:
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and node.module:
                    imported.add(node.module)
                elif isinstance(node, ast.Import):
                    imported.update(a.name for a in node.names)
        for later in order[i + 1:]:
            assert not any(m.startswith(f"jaxtoss.{later}") for m in imported), (name, later)
