"""bevmod's automation: `nox` runs the default sessions (tests of every package, e2e, lint, typecheck).

Each package's tests run in an environment with only that package and its
declared dependencies, so an undeclared import fails. torch is installed first
as `torch==2.13.0` (a CPU build that lies on the project's machines) wherever a
package needs it, so that no range pulls a CUDA build.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import nox
import tomllib

ROOT = Path(__file__).parent
TORCH = "torch==2.13.0"
nox.options.sessions = ["tests", "e2e", "lint", "typecheck"]
nox.options.default_venv_backend = "venv"
nox.options.reuse_existing_virtualenvs = False


@cache
def members() -> dict[str, Path]:
    """Distribution name -> folder, for every workspace member."""
    found = {}
    for folder in [*sorted((ROOT / "packages").iterdir()), ROOT / "cli"]:
        pyproject = folder / "pyproject.toml"
        if pyproject.is_file():
            found[tomllib.loads(pyproject.read_text())["project"]["name"]] = folder
    return found


def _requirements(folder: Path) -> list[str]:
    project = tomllib.loads((folder / "pyproject.toml").read_text())["project"]
    return [*project.get("dependencies", []), *project.get("optional-dependencies", {}).get("test", [])]


def local_closure(folder: Path) -> list[Path]:
    """The workspace members a package needs, dependencies first, the package last."""
    order: list[Path] = []

    def visit(f: Path) -> None:
        for req in _requirements(f):
            name = req.split(";")[0].split("[")[0].split(">")[0].split("=")[0].split("<")[0].strip()
            if name in members() and members()[name] not in order:
                visit(members()[name])
        if f not in order:
            order.append(f)

    visit(folder)
    return order


def needs_torch(folder: Path) -> bool:
    return any(req.startswith("torch") for f in local_closure(folder) for req in _requirements(f))


def extras(folder: Path) -> str:
    """Every optional extra a package declares (its test extra, optional runtimes), so that their tests run too."""
    optional = tomllib.loads((folder / "pyproject.toml").read_text())["project"].get("optional-dependencies", {})
    return f"[{','.join(sorted(optional))}]" if optional else ""


def install(session: nox.Session, folder: Path) -> None:
    """torch first (the local CPU build), then the local dependencies, then the package with all its extras."""
    if needs_torch(folder):
        session.install(TORCH)
    closure = [f"./{f.relative_to(ROOT)}" for f in local_closure(folder)]
    session.install(*closure[:-1], closure[-1] + extras(folder))


PACKAGES = [f.name for f in members().values()]


@nox.session
@nox.parametrize("package", PACKAGES)
def tests(session: nox.Session, package: str) -> None:
    """Run one package's tests in an environment holding only it and its declared dependencies."""
    folder = next(f for f in members().values() if f.name == package)
    install(session, folder)
    # Tests that check what a package's own environment lacks (e.g. eval without train) run only here.
    session.run("pytest", str((folder / "tests").relative_to(ROOT)), *session.posargs, env={"BEVMOD_ISOLATED_ENV": "1"})


@nox.session
def e2e(session: nox.Session) -> None:
    """Run the `bevmod` command end to end (tests/ at the root) with every package installed."""
    install(session, members()["bevmod"])
    session.run("pytest", "tests", "--ignore", "tests/reliability", *session.posargs)


@nox.session(default=False)
def reliability(session: nox.Session) -> None:
    """Every reliability promise through the command (tests/reliability): bad inputs, damage, kills, full disks."""
    install(session, members()["bevmod"])
    session.run("pytest", "tests/reliability", *session.posargs)


@nox.session
def lint(session: nox.Session) -> None:
    """ruff (lint and formatting), and the figures of the docs against their result files."""
    session.install("ruff==0.17.8")  # pinned: a newer release formats differently (Markdown code blocks too)
    session.run("ruff", "check", ".")
    session.run("ruff", "format", "--check", ".")
    session.run("python", "docs/render.py", "--check")


@nox.session
def typecheck(session: nox.Session) -> None:
    """mypy over every package's sources."""
    install(session, members()["bevmod"])
    session.install("mypy==2.5.0")
    sources = [str((f / "src").relative_to(ROOT)) for f in members().values()]
    session.run("mypy", *sources, *session.posargs)


@nox.session(default=False)
def reproduce(session: nox.Session) -> None:
    """The reproduction study (about an hour on 2 CPU cores): `bevmod reproduce reproduction/`; options pass through."""
    install(session, members()["bevmod"])
    session.run("bevmod", "reproduce", *(session.posargs or ["reproduction"]))
