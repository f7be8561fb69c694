"""graindrill: simulator of the drill-in granary grain condition detector.

A five-rotor burrowing machine in MuJoCo (C or MuJoCo-Warp) coupled to a Hertz-Mindlin
DEM grain bed computed by warp kernels on CPU or GPU. Units are SI; the world is z-up.
"""

__version__ = "0.1.0"
