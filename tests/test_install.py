"""Every subpackage of jaxtoss is listed for installation (a wheel without it would break)."""

import pathlib
import tomllib


def test_all_subpackages_are_packaged():
    root = pathlib.Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])
    found = {"jaxtoss." + ".".join(p.parent.relative_to(root / "jaxtoss").parts)
             for p in (root / "jaxtoss").glob("*/__init__.py")
             if not (root / "jaxtoss" / p.parent.name).is_symlink()}
    assert found <= listed, f"add {sorted(found - listed)} to [tool.setuptools] packages"
