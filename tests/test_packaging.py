"""The package list and package data in pyproject.toml cover the tree (setuptools is told the
packages by hand, since `find` cannot see the configs mapped to `dropjax.configs`)."""
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETUP = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_subpackage_is_listed():
    listed = set(SETUP["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts)
             for p in (ROOT / "dropjax").rglob("__init__.py") if "__pycache__" not in p.parts}
    found |= {"dropjax.configs" + "".join("." + x for x in p.parent.relative_to(
        ROOT / "configs").parts) for p in (ROOT / "configs").rglob("__init__.py")}
    assert found <= listed, sorted(found - listed)
    assert all((ROOT / "configs" if n.startswith("dropjax.configs") else ROOT).exists()
               for n in listed)


def test_every_config_and_data_file_is_package_data():
    globs = SETUP["package-data"]
    assert set(globs["dropjax.configs"]) >= {"*.yaml", "**/*.yaml"}
    assert list((ROOT / "configs").rglob("*.yaml"))
    data = {p.suffix for p in (ROOT / "dropjax" / "data").iterdir()}
    assert data <= {".csv", ".md"}, data  # what "data/*.csv", "data/*.md" ship
    assert set(globs["dropjax"]) >= {"data/*.csv", "data/*.md"}


def test_console_scripts_point_at_existing_entry_points():
    import importlib

    for name, target in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
            "scripts"].items():
        mod, fn = target.split(":")
        assert callable(getattr(importlib.import_module(mod), fn)), name
