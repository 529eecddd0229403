"""UrdfRobot (Pinocchio) against the builtin two-link, the true dynamics, and finite differences."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import BLFRUN
from pydantic import ValidationError

from blfrun.plant.twolink import TwoLink
from blfrun.plant.urdf import UrdfRobot, UrdfRobotConfig

pin = pytest.importorskip("pinocchio")

ROBOTS = Path(__file__).resolve().parents[1] / "scenarios" / "robots"
TWOLINK = ROBOTS / "twolink.urdf"
ARM3 = ROBOTS / "arm3.urdf"
ARM3_BOX_CENTER = np.array([0.35, 0.0, 0.30])
ARM3_BOX_HALF = np.array([0.08, 0.08, 0.08])
ARM3_Q_CENTER = np.array([0.0, 0.37357261, 1.83784812])
FRICTION = dict(friction_viscous=[0.3, 0.2, 0.1], friction_coulomb=[0.5, 0.4, 0.2])


def states(seed: int, k: int, n: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.5, 1.5, size=(4, k, n))


def arm3_states(seed: int, k: int = 6) -> np.ndarray:
    """Random states around the task box's configuration (away from singularities)."""
    s = states(seed, k, 3)
    s[0] = ARM3_Q_CENTER + 0.4 * s[0]
    return s


def mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", A, x)


def true_dynamics(r, q, dq, v, a):
    """M a + C(q, q̇) v + G + F(q̇) from the plant methods."""
    return mv(r.mass_matrix(q), a) + mv(r.coriolis_matrix(q, dq), v) + r.gravity(q) + r.friction(dq)


@pytest.fixture(scope="module")
def urdf2() -> UrdfRobot:
    return UrdfRobot(TWOLINK, "ee", [0, 1], gravity=True, uncertain="masses")


@pytest.fixture(scope="module")
def arm3() -> UrdfRobot:
    return UrdfRobot(ARM3, "ee", [0, 1, 2], mass_scale=1.2, **FRICTION)


# --- the paper's two-link as a URDF ----------------------------------------------------------------
def test_twolink_urdf_matches_builtin(urdf2):
    tl = TwoLink()  # horizontal plane: gravity along −z does not act on the planar motion
    assert urdf2.n == 2 and urdf2.param_names == ["m_joint1", "m_joint2"]
    np.testing.assert_allclose(urdf2.theta_true, tl.theta_true, atol=1e-15)
    q, dq, v, a = states(0, 20, 2)
    pairs = {
        "fk": (urdf2.fk(q), tl.fk(q)),
        "J": (urdf2.jacobian(q), tl.jacobian(q)),
        "Jdot": (urdf2.jacobian_dot(q, dq), tl.jacobian_dot(q, dq)),
        "M": (urdf2.mass_matrix(q), tl.mass_matrix(q)),
        "C": (urdf2.coriolis_matrix(q, dq), tl.coriolis_matrix(q, dq)),
        "G": (urdf2.gravity(q), tl.gravity(q)),
        "F": (urdf2.friction(dq), tl.friction(dq)),
        "Y": (urdf2.regressor(q, dq, v, a)[0], tl.regressor(q, dq, v, a)[0]),
        "y0": (urdf2.regressor(q, dq, v, a)[1], tl.regressor(q, dq, v, a)[1]),
        "ddq": (urdf2.forward_dynamics(q, dq, a), tl.forward_dynamics(q, dq, a)),
    }
    for name, (got, want) in pairs.items():
        assert got.shape == want.shape, name
        np.testing.assert_allclose(got, want, atol=1e-12, err_msg=name)
    x = np.array([0.0, 0.3])
    np.testing.assert_allclose(urdf2.ik(x, q_guess=np.array([0.5, 2.0])), tl.ik(x), atol=1e-12)


# --- parametrisations on arm3 ----------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, p",
    [
        (dict(uncertain="masses", mass_scale=1.2), 3),
        (dict(uncertain="payload", payload_mass=0.5), 1),
        (dict(uncertain="inertial", mass_scale=0.8, payload_mass=0.3), 30),
        (dict(uncertain="masses", mass_scale=1.2, **FRICTION), 9),
        (dict(uncertain="payload", payload_mass=0.5, nominal_friction_known=True, **FRICTION), 1),
    ],
)
def test_regressor_reproduces_true_dynamics(kwargs, p):
    r = UrdfRobot(ARM3, "ee", [0, 1, 2], **kwargs)
    assert r.n_params == p == len(r.theta_true) and r.parametrisation_exact
    q, dq, v, a = arm3_states(1)
    # the full 10·nbodies regressor with the true parameters is the true model's rnea
    zero = np.zeros_like(q)
    Yf = r.full_regressor(q, dq, dq, a)
    np.testing.assert_allclose(Yf @ r.theta_full_true, r.rnea(q, dq, a), atol=1e-12)
    np.testing.assert_allclose(r.full_regressor(q, zero, zero, zero) @ r.theta_full_true, r.gravity(q), atol=1e-12)
    # the Slotine–Li regressor with θ_true and the known part is M a_r + C v_r + G + F of the plant
    Y, y0 = r.regressor(q, dq, v, a)
    assert Y.shape == (6, 3, p) and y0.shape == (6, 3)
    np.testing.assert_allclose(Y @ r.theta_true + y0, true_dynamics(r, q, dq, v, a), atol=1e-10)


def test_masses_mode_scaled_values():
    r = UrdfRobot(ARM3, "ee", [0, 1, 2], mass_scale=1.2)
    # the 0.2 kg tool is merged into the forearm body (1.2 kg)
    np.testing.assert_allclose(r.theta_true, 1.2 * np.array([1.0, 2.0, 1.4]), atol=1e-14)
    assert r.param_names == ["m_yaw", "m_shoulder", "m_elbow"]


def test_payload_column_is_a_point_mass_at_the_frame():
    r = UrdfRobot(ARM3, "ee", [0, 1, 2], uncertain="payload", payload_mass=0.5)
    c = np.array([0.0, 0.0, 0.3])  # ee offset in the elbow joint frame
    expected = pin.Inertia(1.0, c, np.zeros((3, 3))).toDynamicParameters()
    np.testing.assert_allclose(r._Phi[20:30, 0], expected, atol=1e-15)
    np.testing.assert_array_equal(r._Phi[:20], 0.0)
    np.testing.assert_allclose(r.theta_full_true - r.theta_full_nominal, 0.5 * r._Phi[:, 0], atol=1e-14)


def test_out_of_span_plant_is_flagged():
    r = UrdfRobot(ARM3, "ee", [0, 1, 2], uncertain="masses", payload_mass=0.5)
    assert not r.parametrisation_exact and not r.describe()["parametrisation_exact"]
    q, dq, v, a = arm3_states(2)
    Y, y0 = r.regressor(q, dq, v, a)
    assert np.abs(Y @ r.theta_true + y0 - true_dynamics(r, q, dq, v, a)).max() > 1e-3


def test_task_space_identity(arm3):
    q, dq, phi1, phi2 = arm3_states(3)
    J, Jd = arm3.jacobian(q), arm3.jacobian_dot(q, dq)
    Ji = np.linalg.inv(J)
    JiT = np.swapaxes(Ji, -1, -2)
    v_r = mv(Ji, phi2)
    a_r = mv(Ji, phi1 - mv(Jd, v_r))
    Y, y0 = arm3.regressor(q, dq, v_r, a_r)
    psi_theta = mv(JiT, Y @ arm3.theta_true + y0)
    M, C = arm3.mass_matrix(q), arm3.coriolis_matrix(q, dq)
    Mx = JiT @ M @ Ji
    Cx = JiT @ (C - M @ Ji @ Jd) @ Ji
    rhs = mv(Mx, phi1) + mv(Cx, phi2) + mv(JiT, arm3.gravity(q)) + mv(JiT, arm3.friction(dq))
    np.testing.assert_allclose(psi_theta, rhs, atol=1e-9)


# --- plant properties and kinematics ---------------------------------------------------------------
def test_mass_matrix_spd_and_mdot_minus_2c_skew(arm3):
    h = 1e-6
    q, dq = arm3_states(4)[:2]
    M = arm3.mass_matrix(q)
    np.testing.assert_array_equal(M, np.swapaxes(M, -1, -2))
    assert np.linalg.eigvalsh(M).min() > 0
    Mdot = (arm3.mass_matrix(q + h * dq) - arm3.mass_matrix(q - h * dq)) / (2 * h)
    S = Mdot - 2 * arm3.coriolis_matrix(q, dq)
    np.testing.assert_allclose(S, -np.swapaxes(S, -1, -2), atol=1e-8)


def test_forward_dynamics_inverts_the_plant(arm3):
    q, dq, tau, _ = arm3_states(5)
    ddq = arm3.forward_dynamics(q, dq, tau)
    np.testing.assert_allclose(true_dynamics(arm3, q, dq, dq, ddq), tau, atol=1e-10)


def test_jacobian_and_jacobian_dot_finite_differences(arm3):
    h = 1e-6
    q, dq, ddq, _ = arm3_states(6)
    J = arm3.jacobian(q)
    J_fd = np.stack([(arm3.fk(q + h * e) - arm3.fk(q - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(J, J_fd, atol=1e-9)
    Jd = arm3.jacobian_dot(q, dq)
    Jd_fd = (arm3.jacobian(q + h * dq) - arm3.jacobian(q - h * dq)) / (2 * h)
    np.testing.assert_allclose(Jd, Jd_fd, atol=1e-8)
    # LOCAL_WORLD_ALIGNED: J̇ q̇ is the classical acceleration of the frame origin minus J q̈
    m, d = arm3.model, arm3.model.createData()
    for k in range(q.shape[0]):
        pin.forwardKinematics(m, d, q[k], dq[k], ddq[k])
        acc = pin.getFrameClassicalAcceleration(m, d, arm3.frame_id, pin.LOCAL_WORLD_ALIGNED).linear
        np.testing.assert_allclose(Jd[k] @ dq[k], acc - J[k] @ ddq[k], atol=1e-12)
    # second derivative of the position along a path q(t) = q + t q̇ + t²/2 q̈
    x_dd = (arm3.fk(q + h * dq + 0.5 * h * h * ddq) - 2 * arm3.fk(q) + arm3.fk(q - h * dq + 0.5 * h * h * ddq)) / (
        h * h
    )
    np.testing.assert_allclose(mv(J, ddq) + mv(Jd, dq), x_dd, atol=1e-3)


def test_ik_round_trip_and_box(arm3):
    np.testing.assert_allclose(arm3.fk(ARM3_Q_CENTER), ARM3_BOX_CENTER, atol=1e-8)
    q_c = arm3.ik(ARM3_BOX_CENTER)  # from the neutral configuration (a singular one)
    np.testing.assert_allclose(arm3.fk(q_c), ARM3_BOX_CENTER, atol=1e-13)
    smin = np.inf
    for corner in np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T:
        x = ARM3_BOX_CENTER + ARM3_BOX_HALF * corner
        q = arm3.ik(x, q_guess=ARM3_Q_CENTER)
        np.testing.assert_allclose(arm3.fk(q), x, atol=1e-13)
        smin = min(smin, np.linalg.svd(arm3.jacobian(q), compute_uv=False).min())
    assert smin > 0.15
    q, _, _, _ = arm3_states(7)
    for qk in q:
        q_ik = arm3.ik(arm3.fk(qk), q_guess=qk + 0.05)
        np.testing.assert_allclose(q_ik, qk, atol=1e-9)


def test_ik_unreachable():
    r = UrdfRobot(ARM3, "ee", [0, 1, 2])
    with pytest.raises(ValueError, match="did not converge"):
        r.ik(np.array([2.0, 0.0, 0.0]))


def test_batch_shapes(arm3):
    s = np.random.default_rng(8).uniform(-1, 1, size=(4, 2, 5, 3))
    q, dq, v, a = s
    Y, y0 = arm3.regressor(q, dq, v, a)
    assert Y.shape == (2, 5, 3, 9) and y0.shape == (2, 5, 3)
    for idx in np.ndindex(2, 5):
        Y1, y01 = arm3.regressor(q[idx], dq[idx], v[idx], a[idx])
        np.testing.assert_allclose(Y[idx], Y1, atol=1e-14)
        np.testing.assert_allclose(y0[idx], y01, atol=1e-14)
        np.testing.assert_allclose(arm3.mass_matrix(q)[idx], arm3.mass_matrix(q[idx]), atol=1e-14)
        np.testing.assert_allclose(arm3.jacobian_dot(q, dq)[idx], arm3.jacobian_dot(q[idx], dq[idx]), atol=1e-14)
        np.testing.assert_allclose(
            arm3.forward_dynamics(q, dq, a)[idx], arm3.forward_dynamics(q[idx], dq[idx], a[idx]), atol=1e-12
        )
    assert arm3.fk(q[0, 0]).shape == (3,) and arm3.jacobian(q).shape == (2, 5, 3, 3)


def test_locked_joint_planar_arm():
    r = UrdfRobot(ARM3, "ee", [0, 2], locked_joints={"yaw": 0.3})
    assert r.n == 2 and r.joint_names == ["shoulder", "elbow"]
    assert r.param_names == ["m_shoulder", "m_elbow"]
    full = UrdfRobot(ARM3, "ee", [0, 1, 2])
    q = np.array([0.4, 1.2])
    x_full = full.fk(np.array([0.3, *q]))
    np.testing.assert_allclose(r.fk(q), x_full[[0, 2]], atol=1e-14)
    qq, dq, v, a = states(9, 4, 2)
    Y, y0 = r.regressor(qq, dq, v, a)
    np.testing.assert_allclose(Y @ r.theta_true + y0, true_dynamics(r, qq, dq, v, a), atol=1e-10)


def test_gravity_options():
    q = np.array([0.1, 0.5, 1.0])
    g_on = UrdfRobot(ARM3, "ee", [0, 1, 2]).gravity(q)
    assert np.abs(g_on).max() > 1.0
    np.testing.assert_array_equal(UrdfRobot(ARM3, "ee", [0, 1, 2], gravity=False).gravity(q), 0.0)
    g2 = UrdfRobot(ARM3, "ee", [0, 1, 2], gravity=[0.0, 0.0, -19.62]).gravity(q)
    np.testing.assert_allclose(g2, 2 * g_on, atol=1e-13)


def test_describe(arm3):
    d = arm3.describe()
    assert d["urdf"] == str(ARM3) and d["frame"] == "ee" and d["task_axes"] == [0, 1, 2]
    assert d["uncertain"] == "masses" and d["locked_joints"] == {}
    assert d["param_names"][:3] == ["m_yaw", "m_shoulder", "m_elbow"] and len(d["param_names"]) == 9
    assert d["param_names"][3:6] == ["fv_yaw", "fv_shoulder", "fv_elbow"]


# --- errors ----------------------------------------------------------------------------------------
def test_errors(tmp_path):
    with pytest.raises(ValueError, match="nope.urdf"):
        UrdfRobot(tmp_path / "nope.urdf", "ee", [0, 1])
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'>")
    with pytest.raises(ValueError, match="bad.urdf"):
        UrdfRobot(bad, "ee", [0, 1])
    with pytest.raises(ValueError, match=r"frame 'tool0' not found.*'ee'"):
        UrdfRobot(TWOLINK, "tool0", [0, 1])
    with pytest.raises(ValueError, match=r"3 joints \['yaw', 'shoulder', 'elbow'\] but 2 task axes"):
        UrdfRobot(ARM3, "ee", [0, 1])
    with pytest.raises(ValueError, match="locked joint 'wrist'"):
        UrdfRobot(ARM3, "ee", [0, 1], locked_joints={"wrist": 0.0})
    with pytest.raises(ValueError, match="viscous friction needs 3"):
        UrdfRobot(ARM3, "ee", [0, 1, 2], friction_viscous=[0.1, 0.2])
    with pytest.raises(ValueError, match="task_axes"):
        UrdfRobot(ARM3, "ee", [0, 1, 1])


# --- config ----------------------------------------------------------------------------------------
def test_config_build_and_validation():
    cfg = UrdfRobotConfig.model_validate(
        {
            "kind": "urdf",
            "urdf": "robots/arm3.urdf",
            "frame": "ee",
            "task_axes": [0, 1, 2],
            "mass_scale": 1.2,
            "friction_viscous": [0.3, 0.2, 0.1],
        }
    )
    r = cfg.build(ROBOTS.parent)
    assert isinstance(r, UrdfRobot) and r.n == 3 and r.n_params == 6
    np.testing.assert_allclose(r.theta_true[:3], 1.2 * np.array([1.0, 2.0, 1.4]))
    base = {"kind": "urdf", "frame": "ee", "task_axes": [0, 1]}
    for bad in [
        base,  # neither urdf nor example
        {**base, "urdf": "a.urdf", "example": "ur5"},  # both
        {**base, "urdf": "a.urdf", "mass_scale": 0.0},
        {**base, "urdf": "a.urdf", "payload_mass": -1.0},
        {**base, "urdf": "a.urdf", "uncertain": "links"},
        {**base, "urdf": "a.urdf", "colour": "red"},
    ]:
        with pytest.raises(ValidationError):
            UrdfRobotConfig.model_validate(bad)
    for name, field in UrdfRobotConfig.model_fields.items():
        assert field.description, name


def test_config_example_without_package(monkeypatch):
    monkeypatch.setitem(sys.modules, "example_robot_data", None)  # `import example_robot_data` raises ImportError
    cfg = UrdfRobotConfig(kind="urdf", example="ur5", frame="tool0", task_axes=[0, 1, 2])
    with pytest.raises(
        ValueError, match=r"the optional package example-robot-data-loaders \(pip install 'blfrun\[robots\]'\)"
    ):
        cfg.build(Path("."))


def test_config_example_ur5_with_the_wrist_locked():
    pytest.importorskip("example_robot_data")
    wrist = {"wrist_1_joint": -np.pi / 2, "wrist_2_joint": np.pi / 2, "wrist_3_joint": 0.0}
    cfg = UrdfRobotConfig(kind="urdf", example="ur5", frame="tool0", task_axes=[0, 1, 2], locked_joints=wrist,
                          uncertain="payload", payload_mass=2.0)  # fmt: skip
    r = cfg.build(Path("."))
    assert r.joint_names == ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint"]
    assert r.urdf == "example_robot_data:ur5" and r.param_names == ["payload_mass"] and r.parametrisation_exact
    q, dq, v, a = states(11, 4, 3)
    Y, y0 = r.regressor(q, dq, v, a)
    np.testing.assert_allclose(Y @ r.theta_true + y0, true_dynamics(r, q, dq, v, a), atol=1e-9)


def test_module_import_does_not_import_pinocchio():
    code = "import sys, blfrun.plant.urdf; assert 'pinocchio' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_pickle_round_trip(arm3):
    import pickle

    r = pickle.loads(pickle.dumps(arm3))
    q, dq, v, a = arm3_states(10)
    for got, want in zip(r.regressor(q, dq, v, a), arm3.regressor(q, dq, v, a), strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(r.forward_dynamics(q, dq, a), arm3.forward_dynamics(q, dq, a))


# --- inertial values (issue 14 item 18) -----------------------------------------------------------
def _twolink_with(tmp_path: Path, mass1: str, mass2: str = "1.0", name: str = "arm.urdf") -> Path:
    text = TWOLINK.read_text()
    assert text.count('<mass value="1.5"/>') == 1 and text.count('<mass value="1.0"/>') == 1
    text = text.replace('<mass value="1.5"/>', f'<mass value="{mass1}"/>').replace(
        '<mass value="1.0"/>', f'<mass value="{mass2}"/>'
    )
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "mass, why",
    [
        ("abc", "not a finite number"),
        ("nan", "not a finite number"),
        ("1e400", "not a finite number"),
        ("", "not a finite number"),
        ("-1.5", "negative"),
    ],  # fmt: skip
)
def test_bad_mass_is_rejected_naming_the_link_and_file(tmp_path, mass, why):
    path = _twolink_with(tmp_path, mass)
    with pytest.raises(ValueError, match=rf"arm\.urdf'?: link 'link1': <mass value=\"{mass}\"> is {why}"):
        UrdfRobot(path, "ee", [0, 1])


def test_bad_inertia_entry_is_rejected(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(TWOLINK.read_text().replace('ixx="0"', 'ixx="inf"', 1))
    with pytest.raises(ValueError, match=r"link 'link1': <inertia ixx=\"inf\"> is not a finite number"):
        UrdfRobot(path, "ee", [0, 1])


def test_all_zero_masses_are_rejected(tmp_path):
    with pytest.raises(ValueError, match=r"every moving link \['link1', 'link2', 'ee'\] has zero mass"):
        UrdfRobot(_twolink_with(tmp_path, "0", "0.0"), "ee", [0, 1])
    assert UrdfRobot(_twolink_with(tmp_path, "0", "1.0", "one.urdf"), "ee", [0, 1]).param_names == ["m_joint2"]


def test_bad_mass_is_one_line_exit_2_from_the_cli(tmp_path):
    (tmp_path / "robots").mkdir()
    _twolink_with(tmp_path / "robots", "abc", name="twolink.urdf")
    scenario = tmp_path / "s.toml"
    scenario.write_text((ROBOTS.parent / "paper-urdf.toml").read_text().replace('name = "paper-urdf"', 'name = "s"'))
    r = subprocess.run([*BLFRUN, "validate", str(scenario)], capture_output=True,
                       text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "s.toml" in lines[0] and "robot" in lines[0] and "twolink.urdf" in lines[0], r.stderr
    assert "link 'link1'" in lines[0] and "Traceback" not in r.stderr


def test_a_description_urdf_copied_away_from_its_meshes_gives_the_same_dynamics(tmp_path):
    """docs/robots.md: package:// mesh URIs need not resolve; only joints and inertials are read."""
    erd = pytest.importorskip("example_robot_data")
    source = Path(erd.getModelPath("ur_description/urdf/ur5_robot.urdf")) / "ur_description/urdf/ur5_robot.urdf"
    assert "package://" in source.read_text()
    copy = tmp_path / "ur5.urdf"
    copy.write_text(source.read_text())
    wrist = {"wrist_1_joint": -np.pi / 2, "wrist_2_joint": np.pi / 2, "wrist_3_joint": 0.0}
    cfg = dict(kind="urdf", frame="tool0", task_axes=[0, 1, 2], locked_joints=wrist)
    from_file = UrdfRobotConfig(urdf=str(copy), **cfg).build(tmp_path)
    from_example = UrdfRobotConfig(example="ur5", **cfg).build(tmp_path)
    q, dq, v, a = states(12, 3, 3)
    np.testing.assert_allclose(from_file.fk(q), from_example.fk(q), atol=1e-14)
    np.testing.assert_allclose(from_file.mass_matrix(q), from_example.mass_matrix(q), atol=1e-12)
    np.testing.assert_allclose(from_file.gravity(q), from_example.gravity(q), atol=1e-12)


def test_actuation_limits_are_the_urdf_effort_and_velocity_per_joint(arm3, tmp_path):
    """Issue 25: `actuation-sanity` takes the URDF's own `<limit effort velocity>` per unlocked joint; a joint with
    effort 0 (or none) gives no limit rather than one every run breaks."""
    lim = arm3.actuation_limits()
    assert [e[0] for e in lim["tau"]] == [40.0, 40.0, 20.0] and [e[0] for e in lim["dq"]] == [3.0, 3.0, 3.0]
    assert lim["tau"][2] == (20.0, "N·m", "URDF effort of joint elbow")
    assert lim["dq"][0] == (3.0, "rad/s", "URDF velocity of joint yaw")
    locked = UrdfRobot(ARM3, "ee", [0, 2], locked_joints={"yaw": 0.0})  # the unlocked joints, in their order
    assert [e[2] for e in locked.actuation_limits()["tau"]] == ["URDF effort of joint shoulder",
                                                                  "URDF effort of joint elbow"]  # fmt: skip
    text = TWOLINK.read_text()
    assert text.count('effort="100"') == 2
    path = tmp_path / "nolimit.urdf"
    path.write_text(text.replace('effort="100"', 'effort="0"', 1))
    lim = UrdfRobot(path, "ee", [0, 1]).actuation_limits()
    assert lim["tau"][0] is None and lim["tau"][1] == (100.0, "N·m", "URDF effort of joint joint2")
    assert TwoLink().actuation_limits()["tau"][0][0] == 28.0  # the builtin arm's documented limit
