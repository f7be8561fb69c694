"""One place that imports and initialises warp, quietly, for the chosen device."""

from __future__ import annotations

import logging
from typing import Any

from graindrill.errors import InputError

_initialised = False


def init_warp(device: str = "cpu") -> Any:
    """Import warp, silence its INFO logging, init it, and check ``device`` exists.

    Returns the ``warp`` module. ``device`` is ``"cpu"`` or ``"cuda"`` (``"cuda:N"``).
    """
    global _initialised
    import warp as wp

    if not _initialised:
        wp.config.log_level = logging.WARNING
        wp.config.enable_backward = False  # no autodiff here: half the kernel compile time
        wp.init()
        _initialised = True
    if device.startswith("cuda") and not wp.is_cuda_available():
        raise InputError("physics.device", device, "'cpu' on this machine (warp sees no CUDA device)")
    return wp
