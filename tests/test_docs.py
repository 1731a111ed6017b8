"""The API reference: ``mkdocs build --strict`` passes, and every public module has a page.

The reference is built from the numpydoc docstrings by mkdocstrings (``mkdocs.yml`` at the
repository root, pages under ``docs/api/``).  Strict mode turns every warning into a failed
build: a docstring griffe cannot parse (a parameter that is not in the signature, a bad
section), a ``:::`` block naming a module that no longer exists, a cross-reference that does not
resolve, a broken link or anchor between the pages, a page that is not in the nav.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
API = ROOT / "docs" / "api"

#: Packages whose modules are not documented by a ``:::`` block: the command line is one thin
#: module per sub-command and is described in ``docs/cli.md``.
UNDOCUMENTED = ("flexpath.cli",)

# The docs tools (mkdocs, mkdocstrings[python], mkdocs-material) are in the 'test' extra, so a
# missing tool fails here rather than skipping the check.


def _public_modules() -> list[str]:
    """Dotted names of the modules of ``src/flexpath`` that the reference must show."""
    names = []
    for path in sorted((SRC / "flexpath").rglob("*.py")):
        parts = path.relative_to(SRC).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]  # a package: its docstring opens its page
        if len(parts) == 1 or any(p.startswith("_") for p in parts):
            continue  # flexpath itself (the index page), __main__, private modules
        name = ".".join(parts)
        if not name.startswith(UNDOCUMENTED):
            names.append(name)
    return names


def _documented_modules() -> set[str]:
    """The identifiers of every ``::: identifier`` block in ``docs/api/*.md``."""
    pattern = re.compile(r"^:::\s+(\S+)", re.MULTILINE)
    return {m for page in API.glob("*.md") for m in pattern.findall(page.read_text("utf-8"))}


def test_every_public_module_has_a_page():
    missing = sorted(set(_public_modules()) - _documented_modules())
    assert not missing, f"modules without a '::: name' block in docs/api/*.md: {missing}"


def test_mkdocs_build_strict(tmp_path):
    # Not -q: quiet mode hides the warnings from the counter that --strict reads.
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},  # mkdocs-material's banner, not a warning
        capture_output=True,
        text=True,
        timeout=600,
    )
    if result.returncode != 0:
        print(result.stderr)
    assert result.returncode == 0, "mkdocs build --strict failed:\n" + result.stderr[-5000:]
