"""The docs cannot drift: every rendered figure matches its committed result file, and no README names a commit."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
READMES = sorted([ROOT / "README.md", ROOT / "cli" / "README.md", *ROOT.glob("packages/*/README.md")])
COMMIT = re.compile(r"`[0-9a-f]{7,40}`")  # a commit as the project's prose wrote them: a short hash in backticks


def test_every_rendered_block_matches_its_result_file():
    result = subprocess.run([sys.executable, "docs/render.py", "--check"], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("readme", READMES, ids=lambda p: str(p.relative_to(ROOT)))
def test_a_readme_says_what_is_and_names_no_commit(readme):
    hashes = [h for h in COMMIT.findall(readme.read_text()) if re.search(r"\d", h) and re.search(r"[a-f]", h)]
    assert not hashes, f"{readme.relative_to(ROOT)} names commits {hashes}: history goes to CHANGELOG.md or docs/"


def test_the_readme_links_only_pages_that_exist():
    for target in re.findall(r"\]\(([^)#]+)", (ROOT / "README.md").read_text()):
        if not target.startswith("http"):
            assert (ROOT / target).exists(), target
