"""The documentation site builds with ``mkdocs build --strict`` (no warnings: broken links and nav
entries, unresolved API cross references, docstrings mkdocstrings cannot parse all fail it)."""
import os
import pathlib
import subprocess
import sys

import pytest

pytest.importorskip("mkdocs")
pytest.importorskip("mkdocstrings_handlers.python")
pytest.importorskip("material")

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_mkdocs_build_strict(tmp_path):
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")   # material's end-of-life banner, not a build warning
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
                           str(ROOT / "mkdocs.yml"), "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    site = tmp_path / "site"
    for page in ("index.html", "quickstart/index.html", "concepts/index.html", "api/tune/index.html",
                 "results/tuning/index.html"):
        assert (site / page).is_file(), page
    # the API reference is generated from the docstrings, not left empty
    api = (site / "api" / "tune" / "index.html").read_text()
    assert 'id="jmpc.tune.AutoMPC"' in api and 'id="jmpc.tune.load_controller"' in api
