"""Robots loaded from a URDF through Pinocchio (docs/robots.md).

The model is reduced to the non-locked joints, and the task variable is the world position of a named
frame restricted to the chosen axes (``task_axes``), so that the task dimension equals the number of joints.

Parametrisation
---------------
Pinocchio's joint-torque regressor is linear in the 10 dynamic parameters of every moving body
(``Y_full(q, q̇, q̈) θ_full = rnea(q, q̇, q̈)``, each body's 10-vector being
``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` with the inertia about the joint frame
origin, as :meth:`pinocchio.Inertia.toDynamicParameters`). The controller's uncertainty is a linear family
``θ_full = θ_known + Φ θ_u``:

* ``"masses"``: one parameter per moving body with nonzero nominal mass, its mass; the body's whole nominal
  10-vector scales with it (Φ column = nominal 10-vector / nominal mass, θ_known = 0 on those bodies).
* ``"payload"``: one unknown point mass at the end-effector frame, rigidly attached to the frame's parent body
  (Φ column = the 10-vector of a unit point mass at the frame's offset, θ_known = the nominal model).
* ``"inertial"``: all 10 parameters of every moving body (Φ = identity, θ_known = 0).

Joint friction ``F_j = f_v,j q̇_j + f_c,j tanh(q̇_j / ε)`` (ε = 1e-3 keeps the dynamics Lipschitz) is either
known (``nominal_friction_known``: in y0) or appended to θ_u (all viscous, then all Coulomb coefficients).

The true plant differs from the nominal model by ``mass_scale`` (every body's mass and inertia scaled alike)
and ``payload_mass`` (a point mass at the end-effector frame). When the true plant lies in the span of the
parametrisation (masses mode without payload, payload mode with ``mass_scale = 1``, inertial mode always)
``Y θ_true + y0`` reproduces the true dynamics exactly; otherwise the difference is unmodelled dynamics and
:attr:`UrdfRobot.parametrisation_exact` is False.

Pinocchio is imported lazily so that importing this module stays cheap.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from blfrun.plant.robot import Robot, RobotSection

if TYPE_CHECKING:  # pragma: no cover
    import pinocchio as pin

__all__ = ["UrdfRobot", "UrdfRobotConfig", "FRICTION_EPS", "GRAVITY", "check_urdf_inertials"]

FRICTION_EPS = 1e-3
"""Smoothing velocity ε of the Coulomb friction F_c tanh(q̇/ε), rad/s."""

GRAVITY = (0.0, 0.0, -9.81)
"""Default gravity acceleration in the URDF's world frame, m/s²."""

_INERTIAL_NAMES = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
UncertainMode = Literal["masses", "payload", "inertial"]


def _point_mass_params(c: np.ndarray) -> np.ndarray:
    """Dynamic-parameter 10-vector of a unit point mass at ``c`` (inertia about the body origin)."""
    cx, cy, cz = (float(v) for v in c)
    # m (‖c‖² I − c cᵀ) in the order [Ixx, Ixy, Iyy, Ixz, Iyz, Izz]
    return np.array(
        [1.0, cx, cy, cz, cy * cy + cz * cz, -cx * cy, cx * cx + cz * cz, -cx * cz, -cy * cz, cx * cx + cy * cy]
    )


def check_urdf_file(path: Path, hint: str = "") -> None:
    """Refuse a URDF path that is missing, a folder, a FIFO or device, or larger than 64 MiB, before parsing.

    Raises
    ------
    ValueError
        ``"URDF file '<path>' <what is wrong>"`` (``hint`` appended when it does not exist).
    """
    from blfrun.core.sections import check_input_file, input_file_errors

    with input_file_errors(f"URDF file {str(path)!r}", hint):
        check_input_file(path, "URDF file")


def check_urdf_inertials(path: Path) -> None:
    """Reject a URDF whose ``<inertial>`` numbers are not finite, or whose masses are negative.

    urdfdom reads an unparsable mass (``"abc"``, ``"nan"``, ``"1e400"``) as 0 and accepts a negative one, so
    such a link would silently become massless (or unphysical) and every check would still pass.

    Parameters
    ----------
    path : Path
        The URDF file.

    Raises
    ------
    ValueError
        Naming the file and the link, if a ``<mass value>`` or an ``<inertia>`` entry is not a finite number,
        or a mass is negative.
    """
    import xml.etree.ElementTree as ET

    from blfrun.core.sections import check_number

    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError):
        return  # malformed XML: Pinocchio's parser reports it (in the message users already know)
    for link in root.iter("link"):
        name = link.get("name", "?")
        for inertial in link.findall("inertial"):
            where = f"URDF file {str(path)!r}: link {name!r}"
            mass = inertial.find("mass")
            entries = [] if mass is None else [("mass value", mass.get("value"))]
            inertia = inertial.find("inertia")
            if inertia is not None:
                entries += [(f"inertia {k}", inertia.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")]
            for what, text in entries:
                try:
                    value = float(text) if text is not None else float("nan")
                except ValueError:
                    value = float("nan")
                if not np.isfinite(value):
                    raise ValueError(f'{where}: <{what}="{text}"> is not a finite number')
                if what == "mass value" and value < 0:
                    raise ValueError(f'{where}: <mass value="{text}"> is negative (a mass in kg must be >= 0)')
                try:  # the scenario number range: 1e300 or a subnormal ended in "All-NaN slice" in the checks
                    check_number(value)
                except ValueError as e:
                    raise ValueError(f"{where}: <{what}>: {e}") from None


def _check_model_masses(model: pin.Model, source: str) -> None:
    """Reject a Pinocchio model (from a URDF or a loader) with a body of non-finite or negative mass."""
    for j in range(1, model.njoints):
        m = float(model.inertias[j].mass)
        if not (np.isfinite(m) and m >= 0):
            raise ValueError(f"URDF {source!r}: the body of joint {model.names[j]!r} has mass {m} (must be >= 0)")


def _joint_limits(model: pin.Model) -> dict[str, list[tuple[float, str, str] | None]]:
    """Per joint of ``model``: its URDF effort limit (as a ``tau`` limit) and velocity limit (as a ``dq`` one).

    A joint without ``<limit>``, or with 0, a negative, an infinite or Pinocchio's "no limit" value (the largest
    double) gives None: no limit rather than a limit of 0 that every run would break.
    """
    out: dict[str, list[tuple[float, str, str] | None]] = {"tau": [], "dq": []}
    for j in range(1, model.njoints):
        name, iv = model.names[j], model.idx_vs[j]
        prismatic = model.joints[j].shortname().startswith("JointModelP")  # PX/PY/PZ, PrismaticUnaligned
        for stem, arr, what, unit in (("tau", model.effortLimit, "effort", "N" if prismatic else "N·m"),
                                      ("dq", model.velocityLimit, "velocity", "m/s" if prismatic else "rad/s")):
            v = float(arr[iv]) if model.nvs[j] == 1 else math.nan
            ok = math.isfinite(v) and 0.0 < v < np.finfo(float).max
            out[stem].append((v, unit, f"URDF {what} of joint {name}") if ok else None)  # fmt: skip
    return out


class UrdfRobot(Robot):
    """A non-redundant arm from a URDF, with the controller's nominal model and the true plant.

    Parameters
    ----------
    urdf : str or Path or pinocchio.Model
        URDF file, or an already-built full Pinocchio model (e.g. from ``example_robot_data``).
    frame : str
        Name of the end-effector frame (a link or a fixed joint of the URDF).
    task_axes : sequence of int
        World position components (0 = x, 1 = y, 2 = z) forming the task; their count must equal the number of
        joints left after locking.
    locked_joints : mapping str → float, optional
        Joints to lock, with their angles (rad, or m for prismatic joints).
    gravity : bool or sequence of 3 floats
        True for (0, 0, −9.81) m/s², False for none, or a custom world gravity vector in m/s².
    uncertain : {"masses", "payload", "inertial"}
        Which dynamic parameters the controller does not know (see the module docstring).
    mass_scale : float
        True masses and inertias = nominal × ``mass_scale`` (> 0).
    payload_mass : float
        True point mass in kg carried at the end-effector frame (≥ 0); the nominal payload is zero.
    friction_viscous, friction_coulomb : sequence of float, optional
        True joint friction coefficients, one per (non-locked) joint: viscous in N·m·s/rad, Coulomb in N·m.
    nominal_friction_known : bool
        If True the controller knows the friction exactly (it goes into y0); otherwise the given coefficients
        are appended to θ_u (viscous first, then Coulomb).
    friction_eps : float
        Coulomb smoothing velocity ε in rad/s.
    source : str, optional
        What to report as the model's origin in :meth:`describe` when ``urdf`` is a model.
    urdf_file : str or Path, optional
        The URDF file a model given as ``urdf`` was built from (``urdf_file`` is ``urdf`` itself for a file): what
        another simulator loads (the MuJoCo engine); None when there is none.
    """

    def __init__(
        self,
        urdf: str | Path | pin.Model,
        frame: str,
        task_axes: Sequence[int],
        *,
        locked_joints: Mapping[str, float] | None = None,
        gravity: bool | Sequence[float] = True,
        uncertain: UncertainMode = "masses",
        mass_scale: float = 1.0,
        payload_mass: float = 0.0,
        friction_viscous: Sequence[float] | None = None,
        friction_coulomb: Sequence[float] | None = None,
        nominal_friction_known: bool = False,
        friction_eps: float = FRICTION_EPS,
        source: str | None = None,
        urdf_file: str | Path | None = None,
    ) -> None:
        import pinocchio as pin

        self._pin = pin
        self.urdf_file = None if urdf_file is None else str(urdf_file)
        self.frame = str(frame)
        self.locked_joints = {str(k): float(v) for k, v in (locked_joints or {}).items()}
        self.task_axes = [int(a) for a in task_axes]
        self.uncertain = uncertain
        self.mass_scale = float(mass_scale)
        self.payload_mass = float(payload_mass)
        self.friction_eps = float(friction_eps)
        self.nominal_friction_known = bool(nominal_friction_known)
        if uncertain not in ("masses", "payload", "inertial"):
            raise ValueError(f"uncertain must be 'masses', 'payload' or 'inertial', got {uncertain!r}")
        if not self.mass_scale > 0:
            raise ValueError(f"mass_scale must be > 0, got {mass_scale}")
        if not self.payload_mass >= 0:
            raise ValueError(f"payload_mass must be >= 0, got {payload_mass}")
        if not self.friction_eps > 0:
            raise ValueError(f"friction_eps must be > 0, got {friction_eps}")
        if len(set(self.task_axes)) != len(self.task_axes) or not all(a in (0, 1, 2) for a in self.task_axes):
            raise ValueError(f"task_axes must be distinct entries of 0, 1, 2 (x, y, z), got {list(task_axes)}")

        # --- full model ---------------------------------------------------------------------------
        if isinstance(urdf, pin.Model):
            full = pin.Model(urdf)
            self.urdf = source or "<pinocchio.Model>"
        else:
            path = Path(urdf)
            self.urdf = str(source or path)
            self.urdf_file = str(path)
            check_urdf_file(path)
            check_urdf_inertials(path)
            try:
                full = pin.buildModelFromUrdf(str(path))
            except Exception as exc:  # pinocchio raises ValueError/RuntimeError on malformed files
                raise ValueError(f"could not parse URDF file {str(path)!r}: {exc}") from exc
        _check_model_masses(full, self.urdf)

        # --- lock joints --------------------------------------------------------------------------
        if self.locked_joints:
            q_ref = pin.neutral(full)
            ids = []
            for name, angle in self.locked_joints.items():
                if not full.existJointName(name):
                    movable = [full.names[j] for j in range(1, full.njoints)]
                    raise ValueError(f"locked joint {name!r} is not in the URDF; its joints are {movable}")
                jid = full.getJointId(name)
                iq, nq = full.idx_qs[jid], full.nqs[jid]
                if nq == 1:
                    q_ref[iq] = angle
                elif nq == 2 and full.nvs[jid] == 1:  # continuous (unbounded revolute): cos, sin
                    q_ref[iq : iq + 2] = np.cos(angle), np.sin(angle)
                else:
                    raise ValueError(f"locked joint {name!r} has {nq} configuration variables; only 1-DoF joints")
                ids.append(jid)
            model = pin.buildReducedModel(full, ids, q_ref)
        else:
            model = full
        self.joint_names = [model.names[j] for j in range(1, model.njoints)]
        if not any(model.inertias[j].mass > 0 for j in range(1, model.njoints)):
            links = [f.name for f in model.frames if f.type == pin.FrameType.BODY and f.parentJoint != 0]
            raise ValueError(
                f"URDF {self.urdf!r}: every moving link {links} has zero mass, so the arm has no inertia "
                "(give the links their <inertial><mass value=...> in kg)"
            )
        if model.nq != model.nv:
            bad = [model.names[j] for j in range(1, model.njoints) if model.nqs[j] != model.nvs[j]]
            raise ValueError(
                f"joints {bad} have nq != nv (continuous or multi-DoF joints); use bounded revolute/prismatic "
                "joints (URDF type='revolute' with <limit>) or lock them"
            )
        if model.nv != len(self.task_axes):
            raise ValueError(
                f"after locking {sorted(self.locked_joints)} the model has {model.nv} joints "
                f"{self.joint_names} but {len(self.task_axes)} task axes {self.task_axes}: they must be equal "
                "(lock joints or change task_axes)"
            )
        self.n = model.nv

        # --- gravity ------------------------------------------------------------------------------
        if isinstance(gravity, bool | np.bool_):
            g = np.array(GRAVITY if gravity else (0.0, 0.0, 0.0))
        else:
            g = np.asarray(gravity, dtype=float).reshape(-1)
            if g.shape != (3,):
                raise ValueError(f"gravity vector needs 3 components (m/s²), got {list(g)}")
        self.g = g
        model.gravity.linear = g

        # --- end-effector frame -------------------------------------------------------------------
        if not model.existFrame(self.frame):
            names = [f.name for f in model.frames]
            raise ValueError(f"frame {self.frame!r} not found in {self.urdf!r}; available frames: {names}")
        self.frame_id = model.getFrameId(self.frame)
        fr = model.frames[self.frame_id]
        self._frame_parent = int(fr.parentJoint)
        self._frame_offset = np.array(fr.placement.translation, dtype=float)

        # --- true plant ---------------------------------------------------------------------------
        true = pin.Model(model)
        for j in range(1, true.njoints):
            I = true.inertias[j]
            true.inertias[j] = pin.Inertia(
                self.mass_scale * I.mass, np.array(I.lever), self.mass_scale * np.array(I.inertia)
            )
        if self.payload_mass > 0:
            if self._frame_parent == 0:
                raise ValueError(f"frame {self.frame!r} is attached to the fixed base: it cannot carry a payload")
            pl = pin.Inertia(self.payload_mass, self._frame_offset, np.zeros((3, 3)))
            true.inertias[self._frame_parent] = true.inertias[self._frame_parent] + pl
        true.gravity.linear = g
        self.model, self.data = model, model.createData()
        self.true_model, self.true_data = true, true.createData()

        # --- parametrisation θ_full = θ_known + Φ θ_u ----------------------------------------------
        nb = model.njoints - 1
        theta_nom = np.concatenate([model.inertias[j].toDynamicParameters() for j in range(1, nb + 1)])
        self.theta_full_nominal = theta_nom
        self.theta_full_true = np.concatenate([true.inertias[j].toDynamicParameters() for j in range(1, nb + 1)])
        cols: list[np.ndarray] = []
        names: list[str] = []
        theta_true_dyn: list[float] = []
        theta_known = theta_nom.copy()
        if uncertain == "masses":
            for b in range(nb):
                m_b = theta_nom[10 * b]
                if m_b <= 0.0:
                    continue  # massless body: nothing to scale, known exactly (zero)
                col = np.zeros(10 * nb)
                col[10 * b : 10 * b + 10] = theta_nom[10 * b : 10 * b + 10] / m_b
                cols.append(col)
                names.append(f"m_{self.joint_names[b]}")
                theta_true_dyn.append(self.mass_scale * m_b)
                theta_known[10 * b : 10 * b + 10] = 0.0
        elif uncertain == "payload":
            if self._frame_parent == 0:
                raise ValueError(f"frame {self.frame!r} is attached to the fixed base: it cannot carry a payload")
            col = np.zeros(10 * nb)
            b = self._frame_parent - 1
            col[10 * b : 10 * b + 10] = _point_mass_params(self._frame_offset)
            cols.append(col)
            names.append("payload_mass")
            theta_true_dyn.append(self.payload_mass)
        else:  # inertial
            for b in range(nb):
                for k, pname in enumerate(_INERTIAL_NAMES):
                    col = np.zeros(10 * nb)
                    col[10 * b + k] = 1.0
                    cols.append(col)
                    names.append(f"{pname}_{self.joint_names[b]}")
            theta_true_dyn.extend(self.theta_full_true)
            theta_known[:] = 0.0
        self._Phi = np.stack(cols, axis=1) if cols else np.zeros((10 * nb, 0))
        self._theta_known = theta_known
        self._theta_true_dyn = np.asarray(theta_true_dyn, dtype=float)
        residual = self.theta_full_true - theta_known - self._Phi @ self._theta_true_dyn
        self.parametrisation_exact = bool(np.abs(residual).max() <= 1e-12 * max(1.0, np.abs(theta_nom).max()))

        # --- friction -----------------------------------------------------------------------------
        def _coeffs(values: Sequence[float] | None, what: str) -> np.ndarray | None:
            if values is None:
                return None
            arr = np.asarray(values, dtype=float).reshape(-1)
            if arr.shape != (self.n,):
                raise ValueError(
                    f"{what} friction needs {self.n} coefficients (joints {self.joint_names}), got {arr.size}"
                )
            return arr

        self.friction_viscous = _coeffs(friction_viscous, "viscous")
        self.friction_coulomb = _coeffs(friction_coulomb, "Coulomb")
        self._fv = np.zeros(self.n) if self.friction_viscous is None else self.friction_viscous
        self._fc = np.zeros(self.n) if self.friction_coulomb is None else self.friction_coulomb
        self._has_friction = self.friction_viscous is not None or self.friction_coulomb is not None
        self._fric_uncertain: list[str] = []  # "viscous" and/or "coulomb", in column order
        theta_fric: list[np.ndarray] = []
        if not self.nominal_friction_known:
            if self.friction_viscous is not None:
                self._fric_uncertain.append("viscous")
                names += [f"fv_{j}" for j in self.joint_names]
                theta_fric.append(self.friction_viscous)
            if self.friction_coulomb is not None:
                self._fric_uncertain.append("coulomb")
                names += [f"fc_{j}" for j in self.joint_names]
                theta_fric.append(self.friction_coulomb)
        self.param_names = names
        self.theta_true = np.concatenate([self._theta_true_dyn, *theta_fric])
        self._p_dyn = self._Phi.shape[1]

        # --- scratch ------------------------------------------------------------------------------
        self._rows = np.asarray(self.task_axes, dtype=np.intp)
        self._zero = np.zeros(self.n)
        self._tril = np.tril_indices(self.n, -1)
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        self._limits = _joint_limits(model)

    def actuation_limits(self) -> dict[str, list[tuple[float, str, str] | None]]:
        """The URDF's ``<limit effort=… velocity=…>`` of each unlocked joint (None where it gives none)."""
        return {k: list(v) for k, v in self._limits.items()}

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_pin"]  # a module is not picklable; Pinocchio's Model and Data are
        return state

    def __setstate__(self, state: dict) -> None:
        import pinocchio as pin

        self.__dict__.update(state)
        self._pin = pin

    # --- helpers ---------------------------------------------------------------------------------
    @staticmethod
    def _flat(*arrays: np.ndarray, n: int) -> tuple[tuple[int, ...], list[np.ndarray]]:
        """Common batch shape and each array as a C-contiguous (N, n) float array (cheap when it already is)."""
        arrs = [a if type(a) is np.ndarray and a.dtype == np.float64 else np.asarray(a, dtype=float) for a in arrays]
        shape = arrs[0].shape
        if any(a.shape != shape for a in arrs[1:]):
            batch = np.broadcast_shapes(*(a.shape[:-1] for a in arrs))
            arrs = [np.broadcast_to(a, (*batch, a.shape[-1] if a.ndim else 0)) for a in arrs]
        else:
            batch = shape[:-1]
        for a in arrs:
            if a.ndim == 0 or a.shape[-1] != n:
                raise ValueError(f"expected arrays of shape (..., {n}), got {a.shape}")
        flat = [(a if a.flags.c_contiguous else np.ascontiguousarray(a)).reshape(-1, n) for a in arrs]
        return batch, flat

    # --- kinematics ------------------------------------------------------------------------------
    def fk(self, q: np.ndarray) -> np.ndarray:
        pin, m, d, fid, rows = self._pin, self.model, self.data, self.frame_id, self._rows
        batch, (Q,) = self._flat(q, n=self.n)
        out = np.empty((Q.shape[0], self.n))
        for k in range(Q.shape[0]):
            pin.forwardKinematics(m, d, Q[k])
            out[k] = pin.updateFramePlacement(m, d, fid).translation[rows]
        return out.reshape(*batch, self.n)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        pin, m, d, fid, rows, lwa = self._pin, self.model, self.data, self.frame_id, self._rows, self._lwa
        batch, (Q,) = self._flat(q, n=self.n)
        out = np.empty((Q.shape[0], self.n, self.n))
        for k in range(Q.shape[0]):
            out[k] = pin.computeFrameJacobian(m, d, Q[k], fid, lwa)[rows]
        return out.reshape(*batch, self.n, self.n)

    def jacobian_dot(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        pin, m, d, fid, rows, lwa = self._pin, self.model, self.data, self.frame_id, self._rows, self._lwa
        batch, (Q, V) = self._flat(q, dq, n=self.n)
        out = np.empty((Q.shape[0], self.n, self.n))
        for k in range(Q.shape[0]):
            pin.computeJointJacobiansTimeVariation(m, d, Q[k], V[k])
            pin.updateFramePlacement(m, d, fid)
            out[k] = pin.getFrameJacobianTimeVariation(m, d, fid, lwa)[rows]
        return out.reshape(*batch, self.n, self.n)

    def ik(
        self,
        x: np.ndarray,
        q_guess: np.ndarray | None = None,
        *,
        tol: float = 1e-13,
        max_iter: int = 200,
    ) -> np.ndarray:
        """Damped least-squares Newton on the task position.

        Starts from ``q_guess`` (or the neutral configuration, then the middle of the joint limits and a few
        seeded random configurations within them); stops when ‖Ω(q) − x‖ ≤ ``tol`` (m). Joint limits are not
        enforced on the result.

        Raises
        ------
        ValueError
            If no start converges (the message gives the closest point reached).
        """
        pin, m, d, fid, rows, lwa = self._pin, self.model, self.data, self.frame_id, self._rows, self._lwa
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.n,):
            raise ValueError(f"ik target needs {self.n} components {self.task_axes}, got {x.size}")
        if q_guess is not None:
            starts = [np.asarray(q_guess, dtype=float).reshape(self.n)]
        else:
            lo = np.where(np.isfinite(self.lower), self.lower, -np.pi)
            hi = np.where(np.isfinite(self.upper), self.upper, np.pi)
            rng = np.random.default_rng(0)
            starts = [np.array(pin.neutral(m)), 0.5 * (lo + hi)] + [rng.uniform(lo, hi) for _ in range(8)]
        eye = np.eye(self.n)
        best: tuple[float, np.ndarray, np.ndarray] = (np.inf, starts[0], starts[0])
        for q0 in starts:
            q = np.array(q0, dtype=float)
            for _ in range(max_iter):
                pin.forwardKinematics(m, d, q)
                e = x - pin.updateFramePlacement(m, d, fid).translation[rows]
                err = float(np.sqrt(e @ e))
                if err < best[0]:
                    best = (err, q.copy(), q0)
                if err <= tol:
                    return q
                J = pin.computeFrameJacobian(m, d, q, fid, lwa)[rows]
                lam2 = 1e-4 * err * err + 1e-14  # vanishes at the solution: Newton's quadratic convergence
                step = J.T @ np.linalg.solve(J @ J.T + lam2 * eye, e)
                sn = float(np.sqrt(step @ step))
                if sn > 0.5:  # at most 0.5 rad per iteration
                    step *= 0.5 / sn
                q = q + step
        err, q_best, q0 = best
        raise ValueError(
            f"ik did not converge to {x.tolist()} (axes {self.task_axes} of frame {self.frame!r}): best residual "
            f"{err:.3e} m at q = {q_best.tolist()} starting from {np.asarray(q0).tolist()}; "
            "the target may be out of reach or at a singularity"
        )

    # --- true dynamics ---------------------------------------------------------------------------
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        pin, m, d = self._pin, self.true_model, self.true_data
        batch, (Q,) = self._flat(q, n=self.n)
        out = np.empty((Q.shape[0], self.n, self.n))
        for k in range(Q.shape[0]):
            out[k] = pin.crba(m, d, Q[k])
        lo, up = self._tril
        out[:, lo, up] = out[:, up, lo]  # crba fills the upper triangle: mirror it
        return out.reshape(*batch, self.n, self.n)

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        pin, m, d = self._pin, self.true_model, self.true_data
        batch, (Q, V) = self._flat(q, dq, n=self.n)
        out = np.empty((Q.shape[0], self.n, self.n))
        for k in range(Q.shape[0]):
            out[k] = pin.computeCoriolisMatrix(m, d, Q[k], V[k])
        return out.reshape(*batch, self.n, self.n)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        pin, m, d = self._pin, self.true_model, self.true_data
        batch, (Q,) = self._flat(q, n=self.n)
        out = np.empty((Q.shape[0], self.n))
        for k in range(Q.shape[0]):
            out[k] = pin.computeGeneralizedGravity(m, d, Q[k])
        return out.reshape(*batch, self.n)

    def friction(self, dq: np.ndarray) -> np.ndarray:
        dq = np.asarray(dq, dtype=float)
        if not self._has_friction:
            return np.zeros_like(dq)
        return self._fv * dq + self._fc * np.tanh(dq / self.friction_eps)

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        pin, m, d = self._pin, self.true_model, self.true_data
        batch, (Q, V, T) = self._flat(q, dq, tau, n=self.n)
        if self._has_friction:
            T = T - self.friction(V)
        out = np.empty((Q.shape[0], self.n))
        for k in range(Q.shape[0]):
            out[k] = pin.aba(m, d, Q[k], V[k], T[k])
        return out.reshape(*batch, self.n)

    def rnea(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, *, true: bool = True) -> np.ndarray:
        """Inverse dynamics M q̈ + C q̇ + G (without friction) of the true (or nominal) model, (..., n)."""
        pin = self._pin
        m, d = (self.true_model, self.true_data) if true else (self.model, self.data)
        batch, (Q, V, A) = self._flat(q, dq, ddq, n=self.n)
        out = np.empty((Q.shape[0], self.n))
        for k in range(Q.shape[0]):
            out[k] = pin.rnea(m, d, Q[k], V[k], A[k])
        return out.reshape(*batch, self.n)

    # --- controller's model ----------------------------------------------------------------------
    def full_regressor(self, q: np.ndarray, dq: np.ndarray, v_r: np.ndarray, a_r: np.ndarray) -> np.ndarray:
        """Slotine–Li regressor over all 10·nbodies parameters, (..., n, 10·nbodies).

        ``Y_SL θ_full = M a_r + C(q, q̇) v_r + G`` with the Christoffel C, from the exact identity
        Y_SL = Y(q, 0, a_r) + ¼ [Y(q, q̇ + v_r, 0) − Y(q, q̇ − v_r, 0)] (the velocity term of rnea is the
        quadratic form of the symmetric Christoffel bilinear map; gravity cancels in the difference).
        """
        pin, m, d, z = self._pin, self.model, self.data, self._zero
        batch, (Q, V, VR, AR) = self._flat(q, dq, v_r, a_r, n=self.n)
        P, Mi = V + VR, V - VR
        out = np.empty((Q.shape[0], self.n, 10 * (m.njoints - 1)))
        for k in range(Q.shape[0]):
            qk = Q[k]
            yp = pin.computeJointTorqueRegressor(m, d, qk, P[k], z)
            ym = pin.computeJointTorqueRegressor(m, d, qk, Mi[k], z)
            ya = pin.computeJointTorqueRegressor(m, d, qk, z, AR[k])
            np.subtract(yp, ym, out=out[k])
            out[k] *= 0.25
            out[k] += ya
        return out.reshape(*batch, self.n, out.shape[-1])

    def regressor(
        self, q: np.ndarray, dq: np.ndarray, v_r: np.ndarray, a_r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        Ysl = self.full_regressor(q, dq, v_r, a_r)
        batch = Ysl.shape[:-2]
        y0 = Ysl @ self._theta_known
        Y = np.zeros((*batch, self.n, self.n_params))
        Y[..., : self._p_dyn] = Ysl @ self._Phi
        if self._has_friction:
            dq = np.asarray(dq, dtype=float)
            if dq.shape != (*batch, self.n):
                dq = np.broadcast_to(dq, (*batch, self.n))
            if self.nominal_friction_known:
                y0 = y0 + self.friction(dq)
            else:
                idx = np.arange(self.n)
                col = self._p_dyn
                for kind in self._fric_uncertain:
                    vals = dq if kind == "viscous" else np.tanh(dq / self.friction_eps)
                    Y[..., idx, col + idx] = vals
                    col += self.n
        return Y, y0

    # --- export for the compiled engine -----------------------------------------------------------
    def chain_arrays(self) -> dict[str, Any] | None:
        """The model as plain arrays for the compiled chain kernel (:mod:`blfrun.kernel_chain`), or None.

        Only a serial chain of 1-DoF revolute joints is exported (joint i's parent is joint i − 1, joints of
        type RX, RY, RZ or RevoluteUnaligned); anything else returns None and runs on the reference engine.

        Returns
        -------
        dict or None
            ``placement_rotation`` (n, 3, 3) and ``placement_translation`` (n, 3): each joint's fixed
            placement in its parent joint's frame (``model.jointPlacements``); ``axis`` (n, 3): the joint axis
            in its own frame; ``body_nominal``, ``body_true`` (n, 10): each body's dynamic parameters
            [m, m c, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz] (inertia about the joint origin) of the nominal model and
            the true plant (mass scale and payload included); ``frame_joint``: 0-based joint carrying the
            end-effector frame (−1: the base), ``frame_translation`` (3,): the frame's offset in that joint's
            frame; ``gravity`` (3,); ``task_axes`` (n,) int; ``Phi`` (10 n, p_dyn) and ``theta_known`` (10 n,)
            of θ_full = θ_known + Φ θ_dyn; ``friction_viscous``, ``friction_coulomb`` (n,) (zeros when not
            given), ``friction_eps``, ``friction``: "none", "known" (compensated in y0) or "estimated", and
            ``friction_estimated``: the estimated kinds in column order ("viscous", "coulomb").
        """
        m = self.model
        n = m.njoints - 1
        aligned = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
        rot = np.zeros((n, 3, 3))
        trans = np.zeros((n, 3))
        axis = np.zeros((n, 3))
        for j in range(1, m.njoints):
            if m.parents[j] != j - 1 or m.nqs[j] != 1 or m.nvs[j] != 1:
                return None
            kind = m.joints[j].shortname()
            if kind in aligned:
                axis[j - 1] = aligned[kind]
            elif kind == "JointModelRevoluteUnaligned":
                axis[j - 1] = np.asarray(m.joints[j].extract().axis, dtype=float)
            else:
                return None
            rot[j - 1] = m.jointPlacements[j].rotation
            trans[j - 1] = m.jointPlacements[j].translation
        if not self._has_friction:
            friction = "none"
        else:
            friction = "known" if self.nominal_friction_known else "estimated"
        return {
            "placement_rotation": rot,
            "placement_translation": trans,
            "axis": axis,
            "body_nominal": self.theta_full_nominal.reshape(n, 10).copy(),
            "body_true": self.theta_full_true.reshape(n, 10).copy(),
            "frame_joint": self._frame_parent - 1,
            "frame_translation": self._frame_offset.copy(),
            "gravity": self.g.copy(),
            "task_axes": np.asarray(self.task_axes, dtype=np.int64),
            "Phi": self._Phi.copy(),
            "theta_known": self._theta_known.copy(),
            "friction_viscous": self._fv.astype(float).copy(),
            "friction_coulomb": self._fc.astype(float).copy(),
            "friction_eps": self.friction_eps,
            "friction": friction,
            "friction_estimated": list(self._fric_uncertain),
        }

    def describe(self) -> dict:
        return {
            **super().describe(),
            "urdf": self.urdf,
            "frame": self.frame,
            "joints": list(self.joint_names),
            "locked_joints": dict(self.locked_joints),
            "task_axes": list(self.task_axes),
            "gravity": self.g.tolist(),
            "uncertain": self.uncertain,
            "mass_scale": self.mass_scale,
            "payload_mass": self.payload_mass,
            "friction_viscous": None if self.friction_viscous is None else self.friction_viscous.tolist(),
            "friction_coulomb": None if self.friction_coulomb is None else self.friction_coulomb.tolist(),
            "nominal_friction_known": self.nominal_friction_known,
            "friction_eps": self.friction_eps,
            "theta_true": self.theta_true.tolist(),
            "parametrisation_exact": self.parametrisation_exact,
        }


class UrdfRobotConfig(RobotSection):
    """Scenario section for a URDF robot (``kind: urdf``)."""

    kind: Literal["urdf"] = Field(description="Robot implementation: a URDF loaded through Pinocchio.")
    urdf: str | None = Field(
        default=None,
        description="URDF file, relative to the scenario file's folder (exactly one of urdf / example).",
    )
    example: str | None = Field(
        default=None,
        description="Name of an example_robot_data robot (optional package; exactly one of urdf / example).",
    )
    frame: str = Field(description="End-effector frame whose world position is the task variable.")
    locked_joints: dict[str, float] = Field(
        default_factory=dict, description="Joints to lock and their angles, rad (m for prismatic joints)."
    )
    task_axes: list[int] = Field(
        description="World position components of the task, 0=x 1=y 2=z; as many as the unlocked joints."
    )
    gravity: bool | list[float] = Field(
        default=True,
        description="True: gravity (0, 0, -9.81) m/s² along world -z; False: none; or a world vector in m/s².",
    )
    uncertain: UncertainMode = Field(
        default="masses",
        description="Uncertain parameters: 'masses' (one mass per body, kg), 'payload' (point mass at the "
        "frame, kg) or 'inertial' (10 parameters per body: kg, kg·m, kg·m²).",
    )
    mass_scale: float = Field(
        default=1.0, gt=0, description="True masses and inertias = nominal × mass_scale (dimensionless)."
    )
    payload_mass: float = Field(default=0.0, ge=0, description="True payload at the end-effector frame, kg.")
    friction_viscous: list[float] | None = Field(
        default=None, description="True viscous friction per unlocked joint, N·m·s/rad."
    )
    friction_coulomb: list[float] | None = Field(
        default=None,
        description="True Coulomb friction per unlocked joint, N·m (smoothed as F_c tanh(q̇/1e-3 rad/s)).",
    )
    nominal_friction_known: bool = Field(
        default=False,
        description="True: the controller knows the friction exactly; False: its coefficients are estimated.",
    )

    @model_validator(mode="after")
    def _one_source(self) -> UrdfRobotConfig:
        if (self.urdf is None) == (self.example is None):
            raise ValueError("give exactly one of 'urdf' (a file) and 'example' (an example_robot_data name)")
        if isinstance(self.gravity, list) and len(self.gravity) != 3:
            raise ValueError(f"gravity vector needs 3 components (m/s²), got {self.gravity}")
        if any(a not in (0, 1, 2) for a in self.task_axes) or len(set(self.task_axes)) != len(self.task_axes):
            raise ValueError(f"task_axes must be distinct entries of 0, 1, 2 (x, y, z), got {self.task_axes}")
        return self

    def build(self, base_dir: Path) -> UrdfRobot:
        """Build the robot; ``urdf`` is resolved relative to ``base_dir`` (the scenario file's folder)."""
        kwargs: dict[str, Any] = dict(
            locked_joints=self.locked_joints,
            gravity=self.gravity,
            uncertain=self.uncertain,
            mass_scale=self.mass_scale,
            payload_mass=self.payload_mass,
            friction_viscous=self.friction_viscous,
            friction_coulomb=self.friction_coulomb,
            nominal_friction_known=self.nominal_friction_known,
        )
        if self.urdf is not None:
            path = Path(self.urdf)
            if not path.is_absolute():
                path = Path(base_dir) / path
            check_urdf_file(path, f" (relative paths are resolved against the scenario file's folder: looked for "
                            f"{path.resolve()})")  # fmt: skip
            return UrdfRobot(path, self.frame, self.task_axes, **kwargs)
        try:
            import example_robot_data
        except ImportError as exc:
            raise ValueError(
                f"robot example {self.example!r} needs the example_robot_data module, from the optional package "
                "example-robot-data-loaders (pip install 'blfrun[robots]'), which is not installed"
            ) from exc
        try:
            loader = example_robot_data.robots_loader.loader(self.example)
        except Exception as exc:
            raise ValueError(f"example_robot_data could not load {self.example!r}: {exc}") from exc
        return UrdfRobot(loader.robot.model, self.frame, self.task_axes, source=f"example_robot_data:{self.example}",
                         urdf_file=getattr(loader, "df_path", None), **kwargs)  # fmt: skip
