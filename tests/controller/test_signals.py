"""The pieces between telemetry and the games: virtual control, command filter, and the lumped
disturbance estimated from telemetry checked against the physics of the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller.attitude_filter import CommandFilter
from controller.disturbance_estimate import DisturbanceObserver
from controller.frames import euler_to_rotation
from controller.games import NominalModel, attitude_game
from controller.learning.irl import GAUSS_NODES, GAUSS_WEIGHTS, retime_nodes
from controller.reference import Circle, FigureEight, Hover
from controller.tracking import ControllerConfig, GameTheoreticController
from controller.virtual_control import solve_virtual_control
from sitl_sim.disturbance import PaperDisturbance
from sitl_sim.vehicle import load_vehicle
from tools.harness import fly


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_virtual_control_inverts_u1(yaw):
    rng = np.random.default_rng(1)
    for _ in range(50):
        u1 = rng.normal(scale=2.0, size=3)
        vc = solve_virtual_control(u1, yaw, 2.33, 9.8, tilt_max=1.5)
        assert not vc.saturated
        rebuilt = -9.8 * np.array([0, 0, 1.0]) + vc.thrust / 2.33 * euler_to_rotation([vc.roll, vc.pitch, yaw])[:, 2]
        assert rebuilt == pytest.approx(u1, abs=1e-9) and vc.u1_applied == pytest.approx(u1)


def test_virtual_control_limits_and_reports_what_it_applies():
    vc = solve_virtual_control(np.array([30.0, 0.0, -20.0]), 0.0, 2.33, 9.8, thrust_max=40.0, tilt_max=0.5)
    assert vc.saturated and vc.thrust <= 40.0 + 1e-9
    assert abs(vc.pitch) <= 0.5 + 1e-9
    rebuilt = -9.8 * np.array([0, 0, 1.0]) + vc.thrust / 2.33 * euler_to_rotation([vc.roll, vc.pitch, 0.0])[:, 2]
    assert vc.u1_applied == pytest.approx(rebuilt)


def _virtual_control_on_arrays(u1, yaw, mass, gravity, thrust_max, tilt_max):  # noqa: ANN001, ANN202
    """The virtual control as first written, on numpy vectors (before its float path): the oracle for the bits."""
    a = np.array([u1[0], u1[1], u1[2] + gravity], dtype=float)
    sat = False
    if a[2] < 0.05 * gravity:
        a[2] = 0.05 * gravity
        sat = True
    horiz = math.hypot(a[0], a[1])
    if horiz > a[2] * math.tan(tilt_max):
        a[:2] *= a[2] * math.tan(tilt_max) / horiz
        sat = True
    norm = float(np.linalg.norm(a))
    if mass * norm > thrust_max:
        a *= thrust_max / (mass * norm)
        norm = thrust_max / mass
        sat = True
    c, s = math.cos(yaw), math.sin(yaw)
    pitch = math.atan((a[0] * c + a[1] * s) / a[2])
    roll = math.asin(max(-1.0, min(1.0, (a[0] * s - a[1] * c) / norm)))
    return mass * norm, roll, pitch, a - np.array([0.0, 0.0, gravity]), sat


def test_virtual_control_is_its_array_form_to_the_bit():
    rng = np.random.default_rng(11)
    seen = set()
    for k in range(4000):  # inside the limits, and past each of them
        u1 = rng.normal(size=3) * rng.choice([0.5, 5.0, 30.0])
        yaw, tmax, tilt = rng.uniform(-4, 4), rng.choice([math.inf, 40.0, 25.0]), rng.choice([1.2, 0.5])
        vc = solve_virtual_control(u1, yaw, 2.33, 9.8, tmax, tilt)
        want = _virtual_control_on_arrays(u1, yaw, 2.33, 9.8, tmax, tilt)
        assert (vc.thrust, vc.roll, vc.pitch, vc.saturated) == (want[0], want[1], want[2], want[4]), k
        assert np.array_equal(vc.u1_applied, want[3]), k
        seen.add(vc.saturated)
    assert seen == {False, True}


def test_the_filters_values_inside_a_tick_are_its_array_form_to_the_bit():
    """CommandFilter.inside in floats against the array form it replaced (the learners' reference nodes)."""
    import scipy.linalg as sla

    rng = np.random.default_rng(4)
    f = CommandFilter(omega=20.0, dt=0.01)
    f.reset(np.array([0.1, -0.2]))
    offsets = 0.01 * GAUSS_NODES
    maps = np.array([sla.expm(f._aug * o)[:2, :] for o in offsets])
    for _ in range(300):
        f.advance()
        f.set(rng.normal(size=2) * rng.choice([1e-3, 0.3, 3.0]))
        w = f.omega
        x = maps[:, 0, 0, None] * f.x + maps[:, 0, 1, None] * f.xdot + maps[:, 0, 2, None] * f.command
        xd = maps[:, 1, 0, None] * f.x + maps[:, 1, 1, None] * f.xdot + maps[:, 1, 2, None] * f.command
        want = np.stack([x, xd, w * w * (f.command - x) - 2.0 * w * xd], axis=1)
        assert np.array_equal(f.inside(offsets), want)


@pytest.mark.parametrize("traj", [FigureEight(), FigureEight(a=3, b=7.5, tx=4, ty=9.5, height=2, yaw_freq=1.3)],
                         ids=["paper", "other"])
def test_a_figure_eights_nodes_are_its_samples_to_the_bit(traj):
    """FigureEight.nodes (the learners' quadrature nodes in one step, in floats) against sample() at each
    node, which the generic path of reference.at_nodes stacks; and a trajectory without nodes() takes it."""
    from controller.reference import at_nodes

    rng = np.random.default_rng(8)
    for _ in range(300):
        times = (rng.uniform(-5.0, 400.0) + 0.01 * GAUSS_NODES).tolist()
        got, want = traj.nodes(times), at_nodes(Circle(), times)  # (Circle: no nodes(), the generic path)
        s = [traj.sample(t) for t in times]
        assert np.array_equal(got.translation, np.array([[r.pos, r.vel, r.acc] for r in s]))
        assert np.array_equal(got.yaw, np.array([[r.yaw, r.yaw_rate, r.yaw_acc] for r in s]))
        c = [Circle().sample(t) for t in times]
        assert np.array_equal(want.translation, np.array([[r.pos, r.vel, r.acc] for r in c]))
        assert got.translation.shape == (3, 3, 3) and got.yaw.shape == (3, 3)


def test_a_basis_at_one_point_is_its_row_of_many_points_to_the_bit():
    """A basis evaluated at one point (in floats) equals its numpy evaluation of that point as a row."""
    from controller.learning.bases import PolynomialBasis

    rng = np.random.default_rng(9)
    for basis in (PolynomialBasis(6, (2,)), PolynomialBasis(6, (1,)), PolynomialBasis(3, (1, 2, 3))):
        for _ in range(500):
            x = rng.normal(size=basis.dim) * rng.choice([1e-3, 1.0, 1e3])
            assert np.array_equal(basis(x), basis(x[None, :])[0])
            assert basis(x).shape == (basis.size,) and basis(x).dtype == np.float64


def test_command_filter_is_the_exact_solution_of_its_ode():
    f = CommandFilter(omega=20.0, dt=0.01)
    f.reset(np.array([0.1, -0.2]))
    commands = [np.array([0.5, 0.0]), np.array([0.2, 0.3]), np.array([-0.1, 0.1])]
    x0 = np.array([0.1, -0.2, 0.0, 0.0])
    for c in commands:
        f.set(c)
        inside = f.inside(0.01 * GAUSS_NODES)
        w = 20.0

        def ode(t, s, c=c):
            return np.concatenate([s[2:], w * w * (c - s[:2]) - 2 * w * s[2:]])

        sol = solve_ivp(ode, (0, 0.01), x0, rtol=1e-12, atol=1e-14, dense_output=True)
        for g, tau in enumerate(0.01 * GAUSS_NODES):
            s = sol.sol(tau)
            assert inside[g, 0] == pytest.approx(s[:2], abs=1e-10)
            assert inside[g, 1] == pytest.approx(s[2:], abs=1e-9)
            assert inside[g, 2] == pytest.approx(ode(tau, s)[2:], abs=1e-7)
        f.advance()
        x0 = sol.y[:, -1]
        assert f.x == pytest.approx(x0[:2], abs=1e-10) and f.xdot == pytest.approx(x0[2:], abs=1e-9)


@pytest.mark.parametrize("traj", [FigureEight(), Circle(), Hover()], ids=["figure8", "circle", "hover"])
def test_reference_derivatives_are_consistent(traj):
    h = 1e-5
    for t in (0.0, 3.3, 17.0, 91.0):
        a, b, c = traj.sample(t - h), traj.sample(t), traj.sample(t + h)
        assert (c.pos - a.pos) / (2 * h) == pytest.approx(b.vel, abs=1e-6)
        assert (c.vel - a.vel) / (2 * h) == pytest.approx(b.acc, abs=1e-6)
        dyaw = math.remainder(c.yaw - a.yaw, 2 * math.pi) / (2 * h)
        assert dyaw == pytest.approx(b.yaw_rate, abs=1e-6)
        assert (c.yaw_rate - a.yaw_rate) / (2 * h) == pytest.approx(b.yaw_acc, abs=1e-6)
    p = FigureEight().sample(0.0)
    assert p.pos == pytest.approx([0.0, 0.0, 8.0]) and p.yaw == pytest.approx(1.0)


@pytest.mark.parametrize("h, start", [(0.008, 0.0), (0.016, 0.0), (0.01, 0.01), (0.02, 0.0)])
def test_the_reference_is_retimed_to_the_nodes_of_another_interval(h, start):
    """What the controller gave for the nominal 10-ms tick (the reference at t and at the tick's nodes),
    carried to the nodes of an interval of h that begins ``start`` after t (a late sample, or the second
    half of a lost one): the figure eight itself there, to 1e-9."""
    traj, dt, t = FigureEight(), 0.01, 13.37
    at = traj.sample(t)
    nodes = np.array([[r.pos, r.vel, r.acc] for r in (traj.sample(t + dt * g) for g in GAUSS_NODES)])
    got = retime_nodes(np.stack([at.pos, at.vel]), nodes, dt, h, start=start)
    want = np.array([[r.pos, r.vel, r.acc] for r in (traj.sample(t + start + h * g) for g in GAUSS_NODES)])
    assert np.abs(got - want).max() < 1e-9


def test_attitude_lumped_disturbance_from_telemetry_matches_the_physics():
    """Paper plant: v₂ = -K_ϑ ϑ̇_r - J ϑ̈_r + d_ϑ exactly. Its interval mean, estimated from telemetry
    (float32 Euler angles and body rates), must equal the one computed from the known disturbance
    and the controller's own reference filter — never from the simulator's state."""
    v = load_vehicle()
    model = NominalModel.from_vehicle(v)
    cfg = ControllerConfig(thrust_max=v.thrust_max, torque_max=tuple(v.torque_max), learn=False)
    ctrl = GameTheoreticController(model, FigureEight(), cfg)
    obs = DisturbanceObserver(attitude_game(model), tau=0.0)
    game_refs = []
    orig_tick = ctrl.tick

    def tick(tel):
        out = orig_tick(tel)
        obs.update(tel.t, out.xi2, out.u2)
        game_refs.append((tel.t, ctrl.filter.x.copy(), ctrl.filter.xdot.copy(), obs.lumped.copy()))
        return out

    ctrl.tick = tick
    fly(ctrl, duration=22.0, vehicle=v)
    d = PaperDisturbance()
    J, Kt = np.array(model.inertia), np.array(model.drag_rotational)
    errs, sizes = [], []
    traj = FigureEight()
    edges = [e for w in d.windows for e in w]
    for (t0, x0, xd0, _), (t1, x1, xd1, v_est) in zip(game_refs[1000:-1], game_refs[1001:]):
        h = t1 - t0
        if any(t0 - 1e-9 <= e <= t1 + 1e-9 for e in edges):  # d jumps here: its Gauss mean is not exact
            continue
        r0, r1 = traj.sample(t0), traj.sample(t1)
        # the attitude reference held over [t0, t1]: filtered roll/pitch (x, xdot at the ends), analytic yaw
        mean_rate = np.array([*(x1 - x0) / h, math.remainder(r1.yaw - r0.yaw, 2 * math.pi) / h])
        mean_acc = np.array([*(xd1 - xd0) / h, (r1.yaw_rate - r0.yaw_rate) / h])
        mean_d = sum(w * d.sample(np.array([t0 + h * s]))[0, 3:] for s, w in zip(GAUSS_NODES, GAUSS_WEIGHTS))
        truth = -Kt * mean_rate - J * mean_acc + mean_d
        errs.append(np.abs(v_est - truth).max())
        sizes.append(np.abs(truth).max())
    assert len(errs) > 1000
    assert max(errs) < 1e-4 * max(sizes)


def test_waypoint_files_and_named_references(tmp_path):
    from controller.reference import ReferenceFileError, Step, Waypoints, make_trajectory

    f = tmp_path / "w.csv"
    f.write_text("# a climb and a turn\nt,x,y,z,yaw\n0,0,0,0,0\n5,2,0,3,1.5\n10,2,4,3,3.0\n")
    w = make_trajectory(str(f))
    assert isinstance(w, Waypoints)
    for t, p in ((0.0, [0, 0, 0]), (5.0, [2, 0, 3]), (10.0, [2, 4, 3]), (20.0, [2, 4, 3])):
        assert w.sample(t).pos == pytest.approx(p, abs=1e-9)
    h = 1e-5
    s0, s1 = w.sample(3.0 - h), w.sample(3.0 + h)
    assert (s1.pos - s0.pos) / (2 * h) == pytest.approx(w.sample(3.0).vel, abs=1e-5)
    assert w.sample(20.0).vel == pytest.approx([0, 0, 0])
    assert make_trajectory("step").sample(6.0).pos == pytest.approx(Step().end)
    for bad in ("t,x,y\n0,0,0\n1,1,1\n", "t,x,y,z\n0,0,0,0\n0,1,1,1\n", "t,x,y,z\n0,0,0\n1,1,1,1\n"):
        f.write_text(bad)
        with pytest.raises(ReferenceFileError, match="w.csv"):
            make_trajectory(str(f))
    with pytest.raises(ValueError, match="hover, circle, step"):
        make_trajectory("spiral")


def test_exploration_boost_ramps_to_a_capped_multiple_and_the_fade_still_ends_it():
    from controller.learning.exploration import Exploration

    plain, boosted = Exploration(0.5, seed=3), Exploration(0.5, seed=3)
    ratio = {}
    for t in np.linspace(0.0, 40.0, 4001):  # in time order, as a flight asks for it
        if t == 10.0:
            assert boosted.boost(2.0, t, cap=4.0) == 2.0
        if t == 20.0:
            assert boosted.boost(3.0, t, cap=4.0) == 4.0  # capped
        ratio[round(t, 2)] = boosted(t)[0] / plain(t)[0]
    for t, want in ((5.0, 1.0), (11.0, 1.5), (15.0, 2.0), (21.0, 3.0), (30.0, 4.0)):  # ramps over fade_time (2 s)
        assert ratio[t] == pytest.approx(want, rel=1e-9)
    boosted.stop(35.0)
    assert np.all(boosted(37.0) == 0.0) and boosted.scale_at(37.0) == 4.0
