"""The documentation builds without a single warning (Sphinx -W --keep-going, as in CI)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("sphinx")
pytest.importorskip("myst_parser")

DOCS = Path(__file__).resolve().parents[1] / "docs"


def test_docs_build_without_warnings(tmp_path):
    out = tmp_path / "html"
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         "-d", str(tmp_path / "doctrees"), str(DOCS), str(out)],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"sphinx failed:\n{proc.stdout}\n{proc.stderr}"
    method = (out / "method.html").read_text(encoding="utf-8")
    assert "Q_V" in method  # the viable set, in the page's math
    for page in ("index", "interpretations", "user-guide", "api", "reproduction",
                 "benchmarks"):
        assert (out / f"{page}.html").is_file(), page
