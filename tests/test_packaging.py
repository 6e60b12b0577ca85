"""The installed package layout: every package folder is listed, strategies live under
``personalize.strategies`` and the old top-level name is an alias of the same modules."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_folder_is_listed_in_pyproject():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for p in (ROOT / "personalize").rglob("__init__.py")
    }
    assert found <= listed, f"add to [tool.setuptools] packages: {sorted(found - listed)}"
    assert config["package-dir"]["personalize.strategies"] == "strategies"


def test_strategies_import_from_personalize_and_the_old_name_is_the_same_module():
    code = (
        "import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
        "from personalize import strategies as new\n"
        "warnings.simplefilter('ignore', DeprecationWarning)\n"
        "import strategies as old, strategies.cdiffgan as old_cd\n"
        "import personalize.strategies.cdiffgan as new_cd\n"
        "assert old is new and old_cd is new_cd, (old, new)\n"
        "assert 'cdiffgan' in new.available()\n"
        "print(new.__name__)\n"
    )
    # From a neutral folder, so the repository root is not what makes it importable.
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "personalize.strategies"


def test_the_old_name_warns():
    code = "import strategies"
    out = subprocess.run(
        [sys.executable, "-W", "always::DeprecationWarning", "-c", code],
        capture_output=True, text=True, cwd="/",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "personalize import strategies" in out.stderr
