"""The package as `pip install .` gives it, without environment.txt: every module it
imports is one it declares, and the README's Python example runs in a fresh virtual
environment from the repository root."""

from __future__ import annotations

import ast
import importlib.metadata
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "src" / "forcelabel"
#: Distributions a module comes with although it is not its own (matplotlib's toolkits).
PROVIDED_BY = {"mpl_toolkits": "matplotlib"}


def declared() -> set[str]:
    """The distributions pyproject.toml's [project] dependencies and optional
    dependencies (extras) name (lower case)."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    extras = project.get("optional-dependencies", {}).values()
    deps = [*project["dependencies"], *(d for extra in extras for d in extra)]
    return {re.split(r"[<>=!~ \[;]", d, maxsplit=1)[0].lower() for d in deps}


def third_party_imports() -> dict[str, list[str]]:
    """Every top-level module the package imports that is neither the standard
    library's nor its own -> the files importing it (at the top or in a function)."""
    out: dict[str, list[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != "forcelabel":
                    out.setdefault(top, []).append(str(path.relative_to(REPO)))
    return out


def test_every_module_the_package_imports_is_declared():
    dists = importlib.metadata.packages_distributions()
    wanted = declared()
    missing = {}
    for module, where in third_party_imports().items():
        owners = ({d.lower() for d in dists.get(module, [])}
                  | ({PROVIDED_BY[module]} if module in PROVIDED_BY else set()))
        assert owners, f"{module} (imported by {where[0]}) is not installed here: is it a dependency at all?"
        if not owners & wanted:
            missing[module] = where[0]
    assert not missing, f"imported but not in pyproject.toml's dependencies: {missing}"


def readme_example() -> str:
    """The README's Python example: the block after its ``<!-- python-example -->``."""
    text = (REPO / "README.md").read_text()
    match = re.search(r"<!-- python-example -->\n```python\n(.*?)\n```", text, re.S)
    assert match, "README.md has no <!-- python-example --> block"
    return match.group(1)


@pytest.mark.slow
def test_a_fresh_venv_with_pip_install_runs_the_readmes_example(tmp_path: Path):
    """`python -m venv` and `pip install .` (the versions pinned by environment.txt as
    constraints, so that pip takes the CPU build of torch this machine holds and
    downloads nothing new), then the README's example, run from the repository root
    by the venv's interpreter: it labels the grasp and prints its forces. The venv
    sees this interpreter's packages (``--system-site-packages``), so pip checks our
    dependencies against the pins and installs forcelabel alone, not a second copy of
    torch; that every module the package imports is declared is the test above's."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    python = venv / "bin" / "python"
    pins = [line for line in (REPO / "environment.txt").read_text().splitlines()
            if re.match(r"^[A-Za-z0-9_.-]+==", line)]
    constraints = tmp_path / "constraints.txt"
    constraints.write_text("\n".join(pins) + "\n")
    install = subprocess.run([str(python), "-m", "pip", "install", "-q", "-c", str(constraints), str(REPO)],
                             capture_output=True, text=True, timeout=1200)
    assert install.returncode == 0, install.stdout[-3000:] + install.stderr[-3000:]
    run = subprocess.run([str(python), "-c", readme_example()], cwd=REPO, capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    first, *parts = run.stdout.strip().splitlines()
    assert first.startswith("can_power: labelled,"), run.stdout
    assert parts and all(line.strip().endswith(" N") for line in parts), run.stdout
    # and the package came from the venv's site-packages, not this checkout
    where = subprocess.run([str(python), "-c", "import forcelabel; print(forcelabel.__file__)"], cwd=tmp_path,
                           capture_output=True, text=True, check=True).stdout
    assert str(venv) in where
