"""python3 -m tools.opensim_export: loads python/pysrc/musclespace/opensim/export.py by
path (see export.py here) and runs its command line."""
import sys

from .export import main

sys.exit(main())
