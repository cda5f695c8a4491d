"""OpenSim -> musclespace bundle exporter (see README.md)."""
