"""python -m musclespace.opensim: the OpenSim -> bundle exporter's command line."""
import sys

from .export import main

sys.exit(main())
