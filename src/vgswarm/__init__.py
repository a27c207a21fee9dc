"""vgswarm: vision-based gene regulatory network swarm entrapment for UAVs."""

__version__ = "0.1.0"
