"""The import contract of pyproject's [tool.importlinter] (see docs/architecture.md) holds.

`lint-imports` builds apfd's import graph and checks the layers (the pure core imports
nothing above it), that nothing imports a command-line module, and that no sibling modules
import each other in a cycle. Run it alone with `.venv/bin/lint-imports` to see the report.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_import_contract_holds() -> None:
    lint = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(lint), "--no-cache", "--no-logo", "--config", str(REPO / "pyproject.toml")],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout
