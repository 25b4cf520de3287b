"""The package surface: exported names exist, shipped files are found, the apps run."""

import ast
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from hydra import compose, initialize_config_module

import jaxtoss
from jaxtoss import resources


@pytest.mark.parametrize("module", [
    jaxtoss, jaxtoss.flight, jaxtoss.flight.projectile, jaxtoss.flight.shooting,
    jaxtoss.learning, jaxtoss.learning.mixture, jaxtoss.learning.throwing_map, jaxtoss.robot,
    jaxtoss.planning, jaxtoss.planning.qp, jaxtoss.planning.release, jaxtoss.planning.workspace,
    jaxtoss.planning.interception, jaxtoss.planning.planner, jaxtoss.status])
def test_all_names_exist(module):
    assert module.__all__
    for name in module.__all__:
        assert hasattr(module, name), f"{module.__name__}.__all__ lists missing {name!r}"


def test_shipped_files_are_found():
    assert (resources.config_dir() / "toss.yaml").is_file()
    assert resources.asset_path("dual_arm_scene.xml").is_file()
    with pytest.raises(FileNotFoundError, match="no_such_file.xml"):
        resources.asset_path("no_such_file.xml")


def _compose(*overrides):
    from jaxtoss import config

    config.register()
    with initialize_config_module("jaxtoss.configs", version_base="1.3"):
        return compose("toss", overrides=["compilation_cache=null", *overrides])


def test_main_job_plans_the_default_toss_and_writes_it(tmp_path, capsys):
    """The main job is plan_toss: its JSON is the plan, checked against independent physics."""
    import json

    from jaxtoss.__main__ import run
    from jaxtoss.flight import projectile

    code, summary = run(_compose(), tmp_path)
    out = capsys.readouterr().out
    assert code == 0 and summary["status"] == "OK", out
    assert json.loads((tmp_path / "plan.json").read_text())["status"] == "OK"
    assert (tmp_path / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r, icpt = summary["release"], summary["intercept"]
    target = np.asarray(summary["target"]["position"]) + icpt["time"] * np.asarray(
        summary["target"]["velocity"])
    np.testing.assert_allclose(icpt["position"], target, atol=1e-4)  # on the tray's path
    land = projectile.landing(np.asarray(r["position"]), np.asarray(r["velocity"]),
                              summary["eta"], summary["landing_position"][2])
    assert np.linalg.norm(np.asarray(land.position) - summary["landing_position"]) < 0.01
    np.testing.assert_allclose(summary["start_time"]
                               + summary["state_to_go"]["interception_duration"], icpt["time"],
                               atol=1e-3)
    assert "start               in" in out and "planned in" in out


@pytest.mark.parametrize("overrides, code, words", [
    (["target.velocity=[0,-5,0]"], 1, "cannot reach any tossable point of this path in time"),
    (["target.velocity=[0,0,0]"], 1, "no tossable point"),
    (["eta=-1"], 2, "eta"),
    (["planner.backend=foo"], 2, "backend"),
    (["target.position=[1,2]"], 2, "target.position"),
    (["object.mass=-1"], 2, "mass"),
])
def test_main_job_refuses_or_explains_in_one_line(overrides, code, words, tmp_path, capsys):
    from jaxtoss.__main__ import run

    got, summary = run(_compose(*overrides), tmp_path)
    err = capsys.readouterr().err
    assert got == code and words in err, err
    assert err.count("\n") == 1  # one line names the cause
    if code == 1:  # a failed plan is still written, and shows no toss
        saved = json.loads((tmp_path / "plan.json").read_text())
        assert saved["status"] != "OK" and "release" not in saved


def test_dataset_app_writes_and_resumes(tmp_path):
    cmd = [sys.executable, "experiments/make_shooting_dataset.py", "n_positions=64",
           "eta.count=2", f"out_dir={tmp_path}"]
    first = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert "2/2" in first.stdout
    data = np.load(tmp_path / "dataset.npz")
    assert data["velocity"].shape == (2, 64, 3) and data["converged"].all()
    again = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert again.stdout.count("reusing") == 2  # resumed from the per-eta files


# The pipeline's stages in the order data flows; utilities have no stage (0) and the
# package's front (``jaxtoss/__init__.py``, the main job) sees everything (99).
STAGES = {"flight": 1, "learning": 2, "robot": 3, "planning": 4, "motion": 5, "sim": 6,
          "studies": 7}
UTILITIES = {"status", "_checks", "_precision", "_batching", "_packing", "resources", "parallel"}


def _module_name(path, root):
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _stage(name):
    parts = name.split(".")
    if len(parts) == 1 or parts[1] in ("__main__", "config"):
        return 99
    if parts[1] in UTILITIES:
        return 0
    return STAGES.get(parts[1])  # None: a module outside every stage


def _imports(tree, known):
    """The jaxtoss modules an AST imports (``from jaxtoss.a import b`` names ``jaxtoss.a.b``
    when that is a module, else ``jaxtoss.a``); lazy imports inside functions included."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.split(".")[0] == "jaxtoss")
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and (
                node.module.split(".")[0] == "jaxtoss"):
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                yield sub if sub in known else node.module


def import_violations(root):
    files = sorted(p for p in (root / "jaxtoss").rglob("*.py") if not any(
        part in ("assets", "configs") for part in p.relative_to(root / "jaxtoss").parts))
    known = {_module_name(p, root) for p in files}
    bad = []
    for path in files:
        me = _module_name(path, root)
        if _stage(me) is None:
            bad.append(f"{me} belongs to no stage: move it into one (or list it as a utility)")
            continue
        for target in _imports(ast.parse(path.read_text()), known):
            if target not in known:
                bad.append(f"{me} imports {target}, which does not exist")
            elif _stage(target) > _stage(me):
                bad.append(f"{me} (stage {_stage(me)}) imports {target} (stage {_stage(target)})")
    return known, bad


def test_modules_import_only_earlier_stages():
    """Every module imports only its own stage, earlier stages and the utilities; the package
    front (``from jaxtoss import ...``) counts as the last stage, so that form is caught too."""
    root = pathlib.Path(jaxtoss.__file__).resolve().parents[1]
    known, bad = import_violations(root)
    assert {"jaxtoss.flight.projectile", "jaxtoss.planning.release"} <= known
    assert not bad, "\n".join(bad)


def test_the_import_check_catches_backward_imports(tmp_path):
    """The check itself fails on a backward import, in each form."""
    import shutil

    root = pathlib.Path(jaxtoss.__file__).resolve().parents[1]
    shutil.copytree(root / "jaxtoss", tmp_path / "jaxtoss", symlinks=True)
    victim = tmp_path / "jaxtoss" / "flight" / "shooting.py"
    for line in ("from jaxtoss import planner", "from jaxtoss.planning import release",
                 "import jaxtoss.planning.qp", "from jaxtoss.planning.qp import solve",
                 "def f():\n    from jaxtoss import release"):
        victim.write_text((root / "jaxtoss" / "flight" / "shooting.py").read_text()
                          + "\n" + line + "\n")
        _, bad = import_violations(tmp_path)
        assert any(b.startswith("jaxtoss.flight.shooting") for b in bad), line
