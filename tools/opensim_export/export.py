#!/usr/bin/env python3
"""Thin wrapper: the exporter lives in the Python package, at
python/pysrc/musclespace/opensim/export.py (``python -m musclespace.opensim``).

This file loads that module by path, so ``python3 tools/opensim_export/export.py`` and
``python3 -m tools.opensim_export`` work from a source checkout without installing the
wheel."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

PATH = Path(__file__).resolve().parents[2] / "python" / "pysrc" / "musclespace" / "opensim" / "export.py"
PROG = "python3 -m tools.opensim_export"


def load():
    """The exporter module, loaded from PATH (a fresh module object per call)."""
    spec = importlib.util.spec_from_file_location("musclespace_opensim_export", PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv=None) -> int:
    return load().main(argv, prog=PROG)


if __name__ == "__main__":
    sys.exit(main())
