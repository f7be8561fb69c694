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


def check_structure(model: mujoco.MjModel, field: str, value: str) -> None:
    """The detector's kinematic structure: ``shell`` a child of the world on the free joint
    ``shell_free``; each rotor a child of ``shell`` on a hinge ``<rotor>_hinge``; each
    ``<rotor>_motor`` a velocity servo (gain kv > 0, bias -kv x joint speed) driving that hinge."""
    obj = mujoco.mjtObj
    shell = mujoco.mj_name2id(model, obj.mjOBJ_BODY, "shell")
    free = mujoco.mj_name2id(model, obj.mjOBJ_JOINT, "shell_free")
    if model.jnt_type[free] != mujoco.mjtJoint.mjJNT_FREE or model.jnt_bodyid[free] != shell:
        raise InputError(field, value, "an MJCF model whose joint 'shell_free' is a free joint of body 'shell'")
    if model.body_parentid[shell] != 0:
        raise InputError(field, value, "an MJCF model whose body 'shell' is a child of the world body")
    for r in ROTOR_NAMES:
        body = mujoco.mj_name2id(model, obj.mjOBJ_BODY, r)
        j = mujoco.mj_name2id(model, obj.mjOBJ_JOINT, f"{r}_hinge")
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            kind = mujoco.mjtJoint(model.jnt_type[j]).name.replace("mjJNT_", "").lower()
            raise InputError(field, value, f"an MJCF model whose joint '{r}_hinge' is a hinge (it is a {kind} joint)")
        if model.jnt_bodyid[j] != body or model.body_parentid[body] != shell:
            raise InputError(field, value, f"an MJCF model whose joint '{r}_hinge' turns body '{r}', a child of 'shell'")
        if int(model.body_jntnum[body]) != 1:
            n = int(model.body_jntnum[body])
            raise InputError(field, value, f"an MJCF model whose body '{r}' has one joint ('{r}_hinge'), not {n}")
        a = mujoco.mj_name2id(model, obj.mjOBJ_ACTUATOR, f"{r}_motor")
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or model.actuator_trnid[a, 0] != j:
            target = mujoco.mj_id2name(model, obj.mjOBJ_JOINT, int(model.actuator_trnid[a, 0])) or "?"
            raise InputError(field, value, f"an MJCF model whose actuator '{r}_motor' drives joint '{r}_hinge' (it drives {target!r})")
        kv, bias = float(model.actuator_gainprm[a, 0]), model.actuator_biasprm[a]
        if (model.actuator_dyntype[a] != mujoco.mjtDyn.mjDYN_NONE or model.actuator_gaintype[a] != mujoco.mjtGain.mjGAIN_FIXED
                or model.actuator_biastype[a] != mujoco.mjtBias.mjBIAS_AFFINE or not kv > 0 or bias[0] != 0 or bias[1] != 0
                or abs(bias[2] + kv) > 1e-12 * kv):
            raise InputError(field, value, f"an MJCF model whose actuator '{r}_motor' is a velocity servo "
                                           "(<velocity joint=... kv=...>: its control is the speed target, rad/s)")


def add_floor(path: Path, field: str) -> mujoco.MjModel:
    """The model of ``path`` with a rigid floor plane at z = 0 (``physics.floor`` with ``physics.model``)."""
    spec = mujoco.MjSpec.from_file(str(path))
    spec.worldbody.add_geom(name="graindrill_floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5.0, 5.0, 0.1],
                            rgba=[0.8, 0.75, 0.6, 1.0])
    try:
        return spec.compile()
    except ValueError as exc:  # pragma: no cover (the file compiled without the floor)
        raise InputError(field, str(path), f"an MJCF model a floor can be added to ({exc})") from None


def load_model_file(path: str | Path, field: str = "physics.model", floor: bool = False) -> mujoco.MjModel:
    """Load and check an MJCF file; a missing or malformed file is an InputError. ``floor``
    adds a rigid plane at z = 0 (as the parametric builder does for ``physics.floor``)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(field, str(path), "an existing MJCF (.xml) file")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        msg = str(exc).strip().splitlines()
        raise InputError(field, str(path), f"well-formed MJCF; MuJoCo says: {' '.join(msg)[:300]}") from None
    check_model(model, field, str(path))
    check_structure(model, field, str(path))
    return add_floor(path, field) if floor else model
