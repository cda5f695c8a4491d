"""OpenSim model + motion -> musclespace bundle (the exporter; see
tools/opensim_export/README.md for the format and its checks).

``python -m musclespace.opensim --help`` for the command line. Needs the
``opensim`` package (``pip install 'musclespace[opensim]'``) only when an export
runs: importing this package does not import it.
"""
from .export import export, main, parse_args

__all__ = ["export", "main", "parse_args"]
