"""Round-trip and closed-form tests of controller/frames.py (SPEC §1, §2).

Every expected value here is derived independently of the module under test: elementary rotations
built by hand, the matrices T (ENU->NED) and T_b (FLU->FRD) of SPEC §1, SPEC §2's printed R, and
finite differences of the rotation matrix for the body-rate relation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import frames as fr

# ----------------------------------------------------------------------------- helpers / strategies
MARGIN = 0.05  # keep away from the Euler singularity |theta| = pi/2
T = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # ENU -> NED (world)
T_B = np.diag([1.0, -1.0, -1.0])  # FLU -> FRD (body)

tilt = st.floats(min_value=-math.pi / 2 + MARGIN, max_value=math.pi / 2 - MARGIN, allow_nan=False)
# |psi| < pi strictly (the endpoints are the same heading and are tested separately by wrap_pi)
heading = st.floats(min_value=-math.pi + 1e-6, max_value=math.pi - 1e-6, allow_nan=False)
eulers = st.tuples(tilt, tilt, heading).map(np.array)
rate = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
rates3 = st.tuples(rate, rate, rate).map(np.array)
coord = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
vec3 = st.tuples(coord, coord, coord).map(np.array)
any_angle = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)

FAST = settings(max_examples=150, deadline=None)


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=float)


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=float)


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=float)


def zyx(eul):
    """R = Rz(psi) Ry(theta) Rx(phi), built from elementary rotations."""
    phi, theta, psi = eul
    return rz(psi) @ ry(theta) @ rx(phi)


def spec_R(eul):
    """SPEC §2's printed R(vartheta), transcribed literally."""
    f, t, p = eul
    cf, sf, ct, s_t, cp, sp = math.cos(f), math.sin(f), math.cos(t), math.sin(t), math.cos(p), math.sin(p)
    return np.array(
        [
            [cp * ct, sf * s_t * cp - cf * sp, cf * s_t * cp + sf * sp],
            [sp * ct, sf * s_t * sp + cf * cp, cf * s_t * sp - sf * cp],
            [-s_t, sf * ct, cf * ct],
        ]
    )


def skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def vee(S):
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def angdiff(a, b):
    """Smallest signed difference of angles (radians), elementwise."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return np.arctan2(np.sin(d), np.cos(d))


def same_rotation_quat(q1, q2, atol=1e-12):
    """Quaternions q and -q are the same rotation."""
    q1, q2 = np.asarray(q1), np.asarray(q2)
    return min(np.max(np.abs(q1 - q2)), np.max(np.abs(q1 + q2))) < atol


# ----------------------------------------------------------------------------- wrap_pi
@given(any_angle)
@FAST
def test_wrap_pi_range_and_equivalence(a):
    w = fr.wrap_pi(a)
    assert isinstance(w, float)
    assert -math.pi < w <= math.pi
    # same angle: differs from a by a whole number of turns
    k = (a - w) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-9


def test_wrap_pi_endpoints_and_arrays():
    assert fr.wrap_pi(math.pi) == pytest.approx(math.pi)
    assert fr.wrap_pi(-math.pi) == pytest.approx(math.pi)  # (-pi, pi]: -pi maps to +pi
    assert fr.wrap_pi(3 * math.pi) == pytest.approx(math.pi)
    assert fr.wrap_pi(0.0) == 0.0
    assert fr.wrap_pi(2 * math.pi + 0.25) == pytest.approx(0.25)
    assert fr.wrap_pi(-2 * math.pi - 0.25) == pytest.approx(-0.25)
    arr = np.array([-7.0, -math.pi, 0.1, math.pi, 7.0])
    out = fr.wrap_pi(arr)
    assert isinstance(out, np.ndarray) and out.shape == arr.shape
    assert np.all(out > -math.pi) and np.all(out <= math.pi)
    assert np.allclose(np.cos(out), np.cos(arr)) and np.allclose(np.sin(out), np.sin(arr))


# ----------------------------------------------------------------------------- world/body vectors
def test_enu_ned_specific_facts():
    # north = y_enu, east = x_enu, down = -z_enu
    assert np.array_equal(fr.enu_to_ned(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    # a climb (up in ENU) is negative NED z
    climb = fr.enu_to_ned(np.array([0.0, 0.0, 5.0]))
    assert climb[2] == -5.0 and climb[0] == 0.0 and climb[1] == 0.0
    # a move east in ENU (+x) is +y (east) in NED, a move north (+y) is +x (north)
    assert np.array_equal(fr.enu_to_ned(np.array([1.0, 0.0, 0.0])), [0.0, 1.0, 0.0])
    assert np.array_equal(fr.enu_to_ned(np.array([0.0, 1.0, 0.0])), [1.0, 0.0, 0.0])
    # FLU -> FRD: forward stays, left becomes -right, up becomes -down
    assert np.array_equal(fr.flu_to_frd(np.array([1.0, 2.0, 3.0])), [1.0, -2.0, -3.0])


@given(vec3)
@FAST
def test_enu_ned_round_trip_and_matrix(v):
    ned = fr.enu_to_ned(v)
    assert np.allclose(ned, T @ v, rtol=0, atol=0)
    assert np.array_equal(fr.ned_to_enu(ned), v)
    assert np.array_equal(fr.enu_to_ned(fr.ned_to_enu(v)), v)


@given(vec3)
@FAST
def test_flu_frd_round_trip_and_matrix(v):
    frd = fr.flu_to_frd(v)
    assert np.array_equal(frd, T_B @ v)
    assert np.array_equal(fr.frd_to_flu(frd), v)
    assert np.array_equal(fr.flu_to_frd(fr.frd_to_flu(v)), v)


def test_vector_conversions_are_batched():
    rng = np.random.default_rng(1)
    V = rng.normal(size=(7, 3))
    assert np.array_equal(fr.enu_to_ned(V), V @ T.T)
    assert np.array_equal(fr.flu_to_frd(V), V @ T_B.T)
    assert np.array_equal(fr.ned_to_enu(fr.enu_to_ned(V)), V)


def test_T_and_Tb_are_proper_rotations():
    # both conversions are rotations (det +1), as SPEC §1 says ("rotate pi about body x")
    for M in (T, T_B):
        assert np.allclose(M @ M.T, np.eye(3))
        assert np.linalg.det(M) == pytest.approx(1.0)


# ----------------------------------------------------------------------------- Euler / rotation
@given(eulers)
@FAST
def test_euler_to_rotation_matches_spec_and_elementary_product(eul):
    R = fr.euler_to_rotation(eul)
    assert np.allclose(R, spec_R(eul), atol=1e-14)
    assert np.allclose(R, zyx(eul), atol=1e-14)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-13)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_euler_to_rotation_simple_cases():
    # yaw of +90 deg turns body x (forward) to world +y (north in ENU)
    R = fr.euler_to_rotation(np.array([0.0, 0.0, math.pi / 2]))
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # positive pitch (ZYX, about body y) tips the nose down in a z-up world: x -> (cos, 0, -sin)
    R = fr.euler_to_rotation(np.array([0.0, 0.3, 0.0]))
    assert np.allclose(R @ [1, 0, 0], [math.cos(0.3), 0, -math.sin(0.3)], atol=1e-15)
    # positive roll about body x lifts body y (left) upward: y -> (0, cos, sin)
    R = fr.euler_to_rotation(np.array([0.3, 0.0, 0.0]))
    assert np.allclose(R @ [0, 1, 0], [0, math.cos(0.3), math.sin(0.3)], atol=1e-15)


@given(eulers)
@FAST
def test_euler_rotation_round_trip(eul):
    back = fr.rotation_to_euler(fr.euler_to_rotation(eul))
    assert np.allclose(angdiff(back, eul), 0.0, atol=1e-9)
    # and the output is in the documented ranges
    assert abs(back[1]) <= math.pi / 2
    assert -math.pi <= back[0] <= math.pi and -math.pi <= back[2] <= math.pi


# ----------------------------------------------------------------------------- quaternions
@given(eulers)
@FAST
def test_euler_quaternion_rotation_consistency(eul):
    q = fr.euler_to_quaternion(eul)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-14)
    # quaternion -> matrix equals the Euler matrix
    assert np.allclose(fr.quaternion_to_rotation(q), zyx(eul), atol=1e-13)
    # the quaternion is the product of the elementary half-angle quaternions qz * qy * qx
    phi, theta, psi = eul
    qx = np.array([math.cos(phi / 2), math.sin(phi / 2), 0, 0])
    qy = np.array([math.cos(theta / 2), 0, math.sin(theta / 2), 0])
    qz = np.array([math.cos(psi / 2), 0, 0, math.sin(psi / 2)])
    assert same_rotation_quat(fr.quat_multiply(fr.quat_multiply(qz, qy), qx), q, atol=1e-13)
    # Euler -> quaternion -> Euler
    assert np.allclose(angdiff(fr.quaternion_to_euler(q), eul), 0.0, atol=1e-9)
    # rotation -> quaternion -> rotation, and w >= 0
    q2 = fr.rotation_to_quaternion(zyx(eul))
    assert q2[0] >= 0.0
    assert same_rotation_quat(q2, q, atol=1e-12)
    assert np.allclose(fr.quaternion_to_rotation(q2), zyx(eul), atol=1e-13)


@given(st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1))
@FAST
def test_rotation_to_quaternion_every_branch(q):
    """Shepperd's method has four branches; random quaternions (any w sign, any dominant axis)."""
    q = np.array(q) / np.linalg.norm(q)
    R = fr.quaternion_to_rotation(q)
    back = fr.rotation_to_quaternion(R)
    assert back[0] >= 0.0
    assert np.linalg.norm(back) == pytest.approx(1.0, abs=1e-12)
    assert same_rotation_quat(back, q, atol=1e-10)


@pytest.mark.parametrize(
    "R",
    [
        np.diag([1.0, -1.0, -1.0]),  # half turn about x (trace -1)
        np.diag([-1.0, 1.0, -1.0]),  # about y
        np.diag([-1.0, -1.0, 1.0]),  # about z
        np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),  # T
    ],
)
def test_rotation_to_quaternion_half_turns(R):
    q = fr.rotation_to_quaternion(R)
    assert np.allclose(fr.quaternion_to_rotation(q), R, atol=1e-14)


@given(eulers, vec3)
@FAST
def test_quaternion_product_composes_rotations(eul, v):
    a = fr.euler_to_quaternion(eul)
    b = fr.euler_to_quaternion(eul[::-1] * 0.5)
    Rab = fr.quaternion_to_rotation(fr.quat_multiply(a, b))
    assert np.allclose(Rab, fr.quaternion_to_rotation(a) @ fr.quaternion_to_rotation(b), atol=1e-12)
    # conjugate is the inverse
    e = fr.quat_multiply(a, fr.quat_conjugate(a))
    assert np.allclose(e, [1, 0, 0, 0], atol=1e-14)
    # rotating a vector with q (x) v (x) q*  equals R v
    vq = np.concatenate([[0.0], v])
    rotated = fr.quat_multiply(fr.quat_multiply(a, vq), fr.quat_conjugate(a))
    assert np.allclose(rotated[1:], fr.quaternion_to_rotation(a) @ v, atol=1e-9)


# ----------------------------------------------------------------------------- ENU/FLU <-> NED/FRD attitude
@given(eulers, vec3)
@FAST
def test_quaternion_ned_frd_agrees_with_matrices(eul, v_body):
    q_enu = fr.euler_to_quaternion(eul)
    q_ned = fr.quat_enu_flu_to_ned_frd(q_enu)
    assert q_ned[0] >= 0.0
    assert np.linalg.norm(q_ned) == pytest.approx(1.0, abs=1e-14)
    R_enu_flu = zyx(eul)
    R_ned_frd = fr.quaternion_to_rotation(q_ned)
    assert np.allclose(R_ned_frd, T @ R_enu_flu @ T_B, atol=1e-12)
    # a body vector expressed in the world: the same physical vector either way
    world_enu = R_enu_flu @ v_body
    world_ned = R_ned_frd @ fr.flu_to_frd(v_body)
    assert np.allclose(fr.enu_to_ned(world_enu), world_ned, atol=1e-9)
    # and back
    q_back = fr.quat_ned_frd_to_enu_flu(q_ned)
    assert q_back[0] >= 0.0
    assert same_rotation_quat(q_back, q_enu, atol=1e-12)


@given(eulers)
@FAST
def test_quaternion_enu_flu_from_ned_frd_round_trip(eul):
    q_ned = fr.euler_to_quaternion(eul)  # any attitude, now read as FRD -> NED
    q_enu = fr.quat_ned_frd_to_enu_flu(q_ned)
    assert np.allclose(fr.quaternion_to_rotation(q_enu), T.T @ fr.quaternion_to_rotation(q_ned) @ T_B.T, atol=1e-12)
    assert same_rotation_quat(fr.quat_enu_flu_to_ned_frd(q_enu), q_ned, atol=1e-12)


@given(eulers, vec3)
@FAST
def test_the_setpoints_float_paths_are_the_array_paths_to_the_bit(eul, v):
    """What the companion sends (an attitude setpoint's quaternion, a torque in FRD) from floats, as the
    array functions give it, and the rotation the matrices give."""
    q = fr.euler_enu_flu_to_quat_ned_frd(*eul)
    assert type(q) is list and all(type(x) is float for x in q)
    assert np.array_equal(np.array(q), fr.quat_enu_flu_to_ned_frd(fr.euler_to_quaternion(eul)))
    R_enu = fr.quaternion_to_rotation(fr.euler_to_quaternion(eul))
    assert np.allclose(fr.quaternion_to_rotation(np.array(q)), T @ R_enu @ T_B, atol=1e-12) and q[0] >= 0
    frd = fr.flu_to_frd_floats(*v)
    assert np.array_equal(np.array(frd), fr.flu_to_frd(v)) and all(type(x) is float for x in frd)
    assert np.array_equal(np.array(fr.frd_to_flu_floats(*v)), fr.frd_to_flu(v))


def test_level_attitudes_in_ned():
    # level, facing east in ENU (yaw 0): in NED level (roll = pitch = 0), yaw +90 deg (east)
    e = fr.euler_enu_flu_to_ned_frd(np.array([0.0, 0.0, 0.0]))
    assert np.allclose(e, [0.0, 0.0, math.pi / 2], atol=1e-12)
    # facing north in ENU (yaw +90 deg): NED yaw 0
    e = fr.euler_enu_flu_to_ned_frd(np.array([0.0, 0.0, math.pi / 2]))
    assert np.allclose(e, [0.0, 0.0, 0.0], atol=1e-12)
    # the FRD z axis of a level vehicle points down (NED +z)
    R = fr.quaternion_to_rotation(fr.quat_enu_flu_to_ned_frd(np.array([1.0, 0.0, 0.0, 0.0])))
    assert np.allclose(R @ [0, 0, 1], [0, 0, 1], atol=1e-15)


@given(eulers)
@FAST
def test_euler_ned_frd_facts(eul):
    phi, theta, psi = eul
    e_ned = fr.euler_enu_flu_to_ned_frd(eul)
    # roll_NED = roll_ENU, pitch_NED = -pitch_ENU, yaw_NED = pi/2 - yaw_ENU (wrapped)
    assert angdiff(e_ned[0], phi) == pytest.approx(0.0, abs=1e-9)
    assert e_ned[1] == pytest.approx(-theta, abs=1e-9)
    assert angdiff(e_ned[2], math.pi / 2 - psi) == pytest.approx(0.0, abs=1e-9)
    assert -math.pi <= e_ned[2] <= math.pi
    # the NED yaw is the heading of the body x axis measured from north towards east
    x_world = fr.enu_to_ned(zyx(eul) @ [1.0, 0.0, 0.0])
    assert angdiff(e_ned[2], math.atan2(x_world[1], x_world[0])) == pytest.approx(0.0, abs=1e-9)
    # and the matrix of the NED Euler angles is T R T_b
    assert np.allclose(zyx(e_ned), T @ zyx(eul) @ T_B, atol=1e-12)
    # round trip
    back = fr.euler_ned_frd_to_enu_flu(e_ned)
    assert np.allclose(angdiff(back, eul), 0.0, atol=1e-9)


@given(heading)
@FAST
def test_yaw_conversion(psi):
    y = fr.yaw_enu_to_ned(psi)
    assert -math.pi < y <= math.pi
    assert angdiff(y, math.pi / 2 - psi) == pytest.approx(0.0, abs=1e-12)
    assert angdiff(fr.yaw_ned_to_enu(y), psi) == pytest.approx(0.0, abs=1e-12)
    # consistent with the full attitude conversion
    e_ned = fr.euler_enu_flu_to_ned_frd(np.array([0.0, 0.0, psi]))
    assert angdiff(e_ned[2], y) == pytest.approx(0.0, abs=1e-9)


def test_yaw_conversion_specific_values_and_arrays():
    assert fr.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)  # east
    assert fr.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)  # north
    assert fr.yaw_enu_to_ned(math.pi) == pytest.approx(-math.pi / 2)  # west
    assert fr.yaw_enu_to_ned(-math.pi / 2) == pytest.approx(math.pi)  # south, wrapped to +pi
    arr = fr.yaw_enu_to_ned(np.array([0.0, math.pi / 2, math.pi]))
    assert np.allclose(arr, [math.pi / 2, 0.0, -math.pi / 2])


# ----------------------------------------------------------------------------- rates
@given(eulers, rates3)
@FAST
def test_body_rates_match_derivative_of_rotation(eul, deul):
    """skew(omega) = R^T dR/dt for eul(t) = eul + deul t (central difference)."""
    omega = fr.body_rates_from_euler_rates(eul, deul)
    assert np.allclose(omega, fr.euler_rate_matrix(eul) @ deul, atol=1e-15)
    h = 1e-6
    dR = (zyx(eul + h * deul) - zyx(eul - h * deul)) / (2 * h)
    S = zyx(eul).T @ dR
    assert np.allclose(S, -S.T, atol=1e-7)  # skew-symmetric to finite-difference accuracy
    assert np.allclose(vee(S), omega, atol=1e-7)


@given(eulers, rates3)
@FAST
def test_euler_rates_round_trip(eul, deul):
    omega = fr.body_rates_from_euler_rates(eul, deul)
    back = fr.euler_rates_from_body_rates(eul, omega)
    assert np.allclose(back, deul, atol=1e-8 * (1 + np.max(np.abs(deul))) / math.cos(eul[1]) ** 2)
    omega2 = fr.body_rates_from_euler_rates(eul, fr.euler_rates_from_body_rates(eul, deul))
    assert np.allclose(omega2, deul, atol=1e-8 / math.cos(eul[1]) ** 2)


@given(eulers, rates3)
@FAST
def test_body_rates_in_frd_match_ned_attitude_derivative(eul, deul):
    """ATTITUDE rollspeed/pitchspeed/yawspeed: FRD body rates = flu_to_frd(FLU body rates), and they are
    W(eul_NED) applied to the NED Euler rates [phi', -theta', -psi']."""
    omega_flu = fr.body_rates_from_euler_rates(eul, deul)
    omega_frd = fr.flu_to_frd(omega_flu)
    h = 1e-6

    def R_ned(e):
        return T @ zyx(e) @ T_B

    dR = (R_ned(eul + h * deul) - R_ned(eul - h * deul)) / (2 * h)
    assert np.allclose(vee(R_ned(eul).T @ dR), omega_frd, atol=1e-7)
    e_ned = fr.euler_enu_flu_to_ned_frd(eul)
    deul_ned = np.array([deul[0], -deul[1], -deul[2]])
    assert np.allclose(fr.body_rates_from_euler_rates(e_ned, deul_ned), omega_frd, atol=1e-9)


def test_euler_rate_matrix_identity_when_level():
    assert np.allclose(fr.euler_rate_matrix(np.array([0.0, 0.0, 1.234])), np.eye(3))
    # pure yaw rate of a pitched body has a body-x component -sin(theta) psi'
    w = fr.body_rates_from_euler_rates(np.array([0.0, 0.4, 0.0]), np.array([0.0, 0.0, 1.0]))
    assert np.allclose(w, [-math.sin(0.4), 0.0, math.cos(0.4)])


def test_compiled_telemetry_kernel_agrees_with_the_frames_module():
    frames = fr
    """sitl_sim.kernels.ned_telemetry is the hot-path copy of these conversions: it must agree."""
    from sitl_sim.kernels import ned_telemetry

    rng = np.random.default_rng(3)
    for _ in range(200):
        eul = np.array([rng.uniform(-1.4, 1.4), rng.uniform(-1.4, 1.4), rng.uniform(-3.1, 3.1)])
        q = frames.euler_to_quaternion(eul)
        om, p, v, a = (rng.normal(size=3) for _ in range(4))
        out = np.empty(19)
        ned_telemetry(q, om, p, v, a, 9.8, out)
        q_ned = frames.quat_enu_flu_to_ned_frd(q)
        R = frames.quaternion_to_rotation(q)
        assert out[0:3] == pytest.approx(frames.quaternion_to_euler(q_ned), abs=1e-9)
        assert out[3:6] == pytest.approx(frames.flu_to_frd(om), abs=1e-12)
        assert out[6:10] == pytest.approx(q_ned, abs=1e-9)
        assert out[10:13] == pytest.approx(frames.enu_to_ned(p)) and out[13:16] == pytest.approx(frames.enu_to_ned(v))
        assert out[16:19] == pytest.approx(frames.flu_to_frd(R.T @ (a + np.array([0, 0, 9.8]))), abs=1e-9)


@settings(max_examples=2000, deadline=None)
@given(st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                 st.integers(-40, 40).flatmap(lambda k: st.floats(k * math.pi / 2 - 1e-12, k * math.pi / 2 + 1e-12))))
def test_a_scalar_wraps_to_the_bit_as_an_array_does(angle):
    """wrap_pi's float path (Python's %) against its array path (numpy's mod): the same bits."""
    scalar = fr.wrap_pi(angle)
    array = fr.wrap_pi(np.array([angle]))[0]
    assert isinstance(scalar, float) and np.float64(scalar).tobytes() == array.tobytes()
    assert -math.pi < scalar <= math.pi or not math.isfinite(math.pi - angle)


@given(st.lists(st.floats(allow_nan=False, width=32), min_size=3, max_size=3))
def test_three_message_fields_convert_as_their_array_does(v):
    for f in (fr.ned_to_enu, fr.flu_to_frd):
        assert f(list(v)).tobytes() == f(np.array(v)).tobytes()
