"""Shared fixtures.  The catalog cache goes to a per-session temporary folder so
that tests never touch the user's cache and always exercise the parse + cache path."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

# Test the installed package, never the checkout's folders by their bare names:
# `python -m pytest` puts the working directory on sys.path, where `sim`,
# `experiments`, ... would import as top-level modules and hide a broken install.
_ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _ROOT]


@pytest.fixture(scope="session", autouse=True)
def _cache_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("starsmear-cache")
    old = os.environ.get("STARSMEAR_CACHE_DIR")
    os.environ["STARSMEAR_CACHE_DIR"] = str(path)
    yield path
    if old is None:
        os.environ.pop("STARSMEAR_CACHE_DIR", None)
    else:
        os.environ["STARSMEAR_CACHE_DIR"] = old


@pytest.fixture(scope="session")
def hipparcos(_cache_dir):
    from starsmear.catalog.hipparcos import load_hipparcos

    return load_hipparcos()


@pytest.fixture()
def run_cli(capsys):
    """Run ``starsmear`` in-process; returns (exit code, stdout, stderr)."""
    from starsmear.cli.main import main

    def run(*argv):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse errors
            code = exc.code
        out, err = capsys.readouterr()
        return code, out, err

    return run
