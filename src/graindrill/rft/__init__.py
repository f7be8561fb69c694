"""Resistive-force-theory grain model (the fast end of the accuracy/cost range).

:mod:`graindrill.rft.stress`: the Li-Zhang-Goldman 2013 stresses, their 3D extension and
the warp kernels; :mod:`graindrill.rft.effect`: surface elements from the one source of
geometry and the ``rft`` grain effect (``[effects] grain = "rft"``). See docs/rft.md.
"""

from graindrill.rft.effect import RftConfig, RftGrainEffect

__all__ = ["RftConfig", "RftGrainEffect"]
