"""Loading a user's MJCF file in place of the parametric builder, with clear errors."""

from __future__ import annotations

from pathlib import Path

import mujoco

from graindrill.errors import InputError
from graindrill.machine.params import BODY_NAMES, ROTOR_NAMES


def required_names() -> list[tuple[mujoco.mjtObj, str]]:
    """The named elements the simulator reads: bodies, the free joint, hinges, motors."""
    names = [(mujoco.mjtObj.mjOBJ_BODY, b) for b in BODY_NAMES]
    names.append((mujoco.mjtObj.mjOBJ_JOINT, "shell_free"))
    names += [(mujoco.mjtObj.mjOBJ_JOINT, f"{r}_hinge") for r in ROTOR_NAMES]
    names += [(mujoco.mjtObj.mjOBJ_ACTUATOR, f"{r}_motor") for r in ROTOR_NAMES]
    return names


def check_model(model: mujoco.MjModel, field: str, value: str) -> None:
    """Refuse a model that lacks an element the simulator needs."""
    for obj, name in required_names():
        if mujoco.mj_name2id(model, obj, name) < 0:
            kind = obj.name.replace("mjOBJ_", "").lower()
            raise InputError(field, value, f"an MJCF model with a {kind} named {name!r} (the detector's layout, see models/detector.xml)")


def load_model_file(path: str | Path, field: str = "physics.model") -> mujoco.MjModel:
    """Load and check an MJCF file; a missing or malformed file is an InputError."""
    path = Path(path)
    if not path.is_file():
        raise InputError(field, str(path), "an existing MJCF (.xml) file")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        msg = str(exc).strip().splitlines()
        raise InputError(field, str(path), f"well-formed MJCF; MuJoCo says: {' '.join(msg)[:300]}") from None
    check_model(model, field, str(path))
    return model
