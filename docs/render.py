"""Render the figures of the README and docs/ from the committed result files in docs/results/.

A rendered block in a Markdown file is delimited by two comments; the first names
the renderer (a module in docs/renderers/ with ``render(data: dict) -> str``, or
``module.function`` for another function of that signature) and the JSON file it
reads:

    <!-- rendered by speed from docs/results/speed.json -->
    ...Markdown the renderer wrote...
    <!-- end rendered -->

``python docs/render.py`` rewrites every block; ``--check`` changes nothing and
exits 1 naming each block that differs from what its result file renders to
(the test suite runs it, so a figure cannot drift from its source).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BLOCK = re.compile(
    r"(?P<open><!-- rendered by (?P<renderer>[a-z0-9_.]+) from (?P<source>\S+) -->\n)(?P<body>.*?)(?P<close><!-- end rendered -->)",
    re.S,
)


def pages() -> list[Path]:
    """Every Markdown page that may hold a rendered block."""
    return sorted(
        {ROOT / "README.md", *ROOT.glob("docs/*.md"), *ROOT.glob("packages/*/README.md"), ROOT / "cli/README.md"}
    )


def _renderer(name: str):
    if str(ROOT / "docs" / "renderers") not in sys.path:  # so that renderers can import their common module
        sys.path.insert(0, str(ROOT / "docs" / "renderers"))
    module_name, _, function = name.partition(".")
    path = ROOT / "docs" / "renderers" / f"{module_name}.py"
    spec = importlib.util.spec_from_file_location(f"bevmod_docs_renderer_{module_name}", path)
    if spec is None or spec.loader is None or not path.is_file():
        raise SystemExit(f"error: no renderer {path.relative_to(ROOT)}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return getattr(module, function or "render")


def render_page(text: str) -> str:
    """The page with every rendered block made anew from its result file."""

    def block(match: re.Match[str]) -> str:
        data = json.loads((ROOT / match["source"]).read_text())
        body = _renderer(match["renderer"])(data).rstrip("\n") + "\n"
        return match["open"] + body + match["close"]

    return BLOCK.sub(block, text)


def trimmed(report: dict) -> dict:
    """A `bevmod eval` report.json without its PR curves' points (their AP stays): what docs/results/ keeps."""
    for result in report.get("checkpoints", {}).values():
        for curve in result.get("metrics", {}).get("pr_curves", {}).values():
            for key in ("thresholds", "precision", "recall", "iou"):
                curve.pop(key, None)
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 where a block is out of date")
    parser.add_argument("--trim", nargs=2, metavar=("REPORT", "OUT"), help="keep a report.json as a result file")
    args = parser.parse_args(argv)
    if args.trim:
        report, out = map(Path, args.trim)
        out.write_text(json.dumps(trimmed(json.loads(report.read_text())), indent=1) + "\n")
        return 0
    stale = []
    for page in pages():
        if not page.is_file():
            continue
        text = page.read_text()
        rendered = render_page(text)
        if rendered != text:
            stale.append(page.relative_to(ROOT))
            if not args.check:
                page.write_text(rendered)
    if args.check and stale:
        print(f"error: out of date with their result files: {', '.join(map(str, stale))} (run python docs/render.py)")
        return 1
    for page in stale:
        print(f"rendered {page}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
