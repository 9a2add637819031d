"""The stage boundaries: a package imports only the bevmod packages it declares, and declares only those below it.

Layers, bottom up: core; the stages that read raw data or define the network
(synth, label, flow, model), which know nothing of each other; train and eval,
which know nothing of each other either (eval scores checkpoints through the
model package's typed record and predictor); the chain (pipeline); the CLI.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
LAYER = {
    "bevmod-core": 0,
    "bevmod-synth": 1,
    "bevmod-label": 1,
    "bevmod-flow": 1,
    "bevmod-model": 1,
    "bevmod-train": 2,
    "bevmod-eval": 2,
    "bevmod-pipeline": 3,
    "bevmod": 4,
}


def members() -> dict[str, Path]:
    found = {}
    for folder in [*sorted((ROOT / "packages").iterdir()), ROOT / "cli"]:
        if (folder / "pyproject.toml").is_file():
            found[tomllib.loads((folder / "pyproject.toml").read_text())["project"]["name"]] = folder
    return found


def distribution(module: str) -> str:
    """bevmod_core -> bevmod-core; the CLI's bevmod_cli is distributed as bevmod."""
    return "bevmod" if module == "bevmod_cli" else module.replace("_", "-")


def declared(folder: Path) -> set[str]:
    project = tomllib.loads((folder / "pyproject.toml").read_text())["project"]
    names = {
        req.split(";")[0].split("[")[0].split(">")[0].split("=")[0].split("<")[0].strip()
        for req in project["dependencies"]
    }
    return {name for name in names if name in LAYER}


def imported(folder: Path) -> dict[str, set[str]]:
    """bevmod distribution -> the source files (relative) that import it, over the package's src/."""
    found: dict[str, set[str]] = {}
    for path in (folder / "src").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top.startswith("bevmod_"):
                    found.setdefault(distribution(top), set()).add(str(path.relative_to(ROOT)))
    return found


def test_every_workspace_member_has_a_layer():
    assert set(members()) == set(LAYER)


@pytest.mark.parametrize("name", sorted(LAYER))
def test_a_package_imports_only_what_it_declares_and_declares_only_what_lies_below(name):
    folder = members()[name]
    deps = declared(folder)
    above_or_beside = sorted(d for d in deps if LAYER[d] >= LAYER[name])
    assert not above_or_beside, f"{name} declares packages above or beside it: {above_or_beside}"
    undeclared = {dist: files for dist, files in imported(folder).items() if dist != name and dist not in deps}
    assert not undeclared, f"{name} imports packages it does not declare: {undeclared}"


def test_eval_scores_checkpoints_without_the_training_package():
    assert "bevmod-train" not in declared(members()["bevmod-eval"])
