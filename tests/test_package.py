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


def test_main_job_plans_the_default_toss_and_reports_bad_targets():
    from jaxtoss import interception, projectile
    from jaxtoss.__main__ import plan_toss, report

    with initialize_config_module("jaxtoss.configs", version_base="1.3"):
        cfg = compose("toss")
        still = compose("toss", overrides=["target.velocity=[0,0,0]"])
    out = plan_toss(cfg)
    assert out["status"] == "planned", report(out)
    icpt, s, go = out["intercept"], out["release"], out["state_to_go"]
    assert bool(icpt.tossable) and bool(s.feasible)
    # The intercept lies on the tray's path, reached at icpt.time.
    np.testing.assert_allclose(icpt.position, out["target_position"]
                               + icpt.time * out["target_velocity"], atol=1e-4)
    # The release lands on it (recomputed with the exact free-flight model).
    land = projectile.landing(s.position, s.velocity, out["eta"], icpt.position[2])
    assert np.linalg.norm(np.asarray(land.position) - icpt.position) < 0.01
    assert abs(float(land.time) - out["flight_time"]) < 1e-4
    # Eq. 33-37: start now + start_time, the robot moves, the box flies: meets the tray.
    assert float(go.start_time) > 0
    np.testing.assert_allclose(float(go.start_time) + float(go.interception_duration),
                               float(icpt.time), atol=1e-3)
    assert out["min_speed"] <= np.linalg.norm(s.velocity) + 1e-6  # joint limits cost speed
    assert "start the robot in" in report(out)
    bad = plan_toss(still)
    assert bad["status"] == f"no intercept: {interception.InterceptStatus.TARGET_STATIONARY.name}"
    assert "release" not in bad and "TARGET_STATIONARY" in report(bad)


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
