"""The model-free learner (SPEC §6 amended): it learns the game of the plant it flies, not of a model.

Oracles are independent of the learner: the GARE of the plant that produced the data (scipy's
Riccati solver on its F, G), the noise the test itself injected, and the data themselves.
"""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

from controller.games import Costs, Game
from controller.gare import relative_error, solve_gare
from controller.learning.bases import quadratic_basis
from controller.learning.calm_gate import CalmGate
from controller.learning.learner import LearnerConfig, LearnerStatus, ModelFreeSettings
from controller.learning.model_free import AxesLayout, Layout, WeakWindow, exact_theta, noise_bias
from controller.learning.model_free_learner import ModelFreeLearner
from controller.learning.sample_noise import SampleNoise
from controller.tracking import behaviour_gain
from tests.controller.learning.linear_data import feed_model_free, simulate_tracking

Z, I = np.zeros((3, 3)), np.eye(3)
A22 = -np.diag([0.4, 0.3, 0.2])  # the plant: damping and input gain per axis, unknown to the learner
B = np.diag([4.0, 5.0, 2.5])
TRUE = Game("true", np.block([[Z, I], [Z, A22]]), np.vstack([Z, B]), Costs.paper())
NOMINAL = Game("nominal", np.block([[Z, I], [Z, -0.09 * I]]), np.vstack([Z, 6.25 * I]), Costs.paper())
KB = behaviour_gain(NOMINAL)  # designed on the wrong model, as a real behaviour policy would be


class _Bases:
    critic = quadratic_basis(6)


def _learn(data, **settings) -> ModelFreeLearner:
    cfg = LearnerConfig(v_estimate="model-free", model_free=ModelFreeSettings(**settings))
    lr = ModelFreeLearner("axes", Costs.paper(), KB, cfg, 0.01)
    feed_model_free(lr, data)
    return lr


@pytest.fixture(scope="module")
def clean():
    return simulate_tracking(A22, B, KB, T=100.0, seed=3)


def test_the_learner_is_built_without_a_model():
    # nothing it is constructed from can carry F, G or a vehicle file: costs, a start gain, settings, the
    # frequencies of the tones the controller injects (signals it generates, not a model) and the *name* of
    # a set of measured signals whose coefficients it learns (controller/learning/known_terms.py: no number in it)
    params = set(inspect.signature(ModelFreeLearner).parameters)
    assert params == {"name", "costs", "K0", "cfg", "dt", "wrap", "gate", "gate_index", "probe_freqs", "terms"}
    assert inspect.signature(ModelFreeLearner).parameters["terms"].annotation in (str, "str")


def test_it_learns_the_true_plants_game_where_the_nominal_one_is_far_away(clean):
    sol, nom = solve_gare(TRUE), solve_gare(NOMINAL)
    assert relative_error(nom.P, sol.P) > 0.25  # the model it could have been given is 27 % off
    lr = _learn(clean)
    assert lr.status is LearnerStatus.LEARNED, lr.describe()
    it = lr.history[-1]
    assert relative_error(it.P(_Bases), sol.P) < 1e-4
    assert relative_error(it.K, sol.K) < 1e-4 and relative_error(it.L, sol.L) < 1e-4
    assert relative_error(lr.history[0].P(_Bases), sol.P) > 0.05  # iteration did the work
    assert np.allclose(lr.gain, it.K)


def test_the_exact_solution_satisfies_the_weak_form_identity_and_a_wrong_one_does_not(clean):
    lr = _learn(clean, min_windows=10**9)  # collect only
    sol, nom = solve_gare(TRUE), solve_gare(NOMINAL)
    lay = lr.layout
    assert lr.residual_at_theta(exact_theta(sol.P, TRUE.G, TRUE.F, lay), sol.K, sol.L) < 1e-4
    assert lr.residual_at_theta(exact_theta(nom.P, NOMINAL.G, NOMINAL.F, lay), nom.K, nom.L) > 1e-2


def test_full_and_per_axis_structures_agree_on_a_decoupled_plant(clean):
    sol = solve_gare(TRUE)
    # the paper's full critic: 63 unknowns, so each half of 100 s is barely determined and the split check
    # (conservative there) would keep it collecting; with the whole flight it is as exact
    full = _learn(clean, structure="full", max_uncertainty=1.0)
    assert isinstance(full.layout, Layout) and full.status is LearnerStatus.LEARNED
    assert relative_error(full.history[-1].P(_Bases), sol.P) < 1e-3


def test_a_steady_unknown_input_is_absorbed_by_the_constant_term():
    data = simulate_tracking(A22, B, KB, T=100.0, seed=4, d=lambda t: np.array([0.3, -0.2, 0.5]))
    lr = _learn(data)
    assert lr.status is LearnerStatus.LEARNED
    assert relative_error(lr.history[-1].P(_Bases), solve_gare(TRUE).P) < 1e-3


def test_noise_is_estimated_from_the_samples_alone():
    rng = np.random.default_rng(0)
    sig = np.array([0.01, 0.02, 0.03, 0.05, 0.04, 0.06])
    K = np.hstack([2.0 * I, 3.0 * I])
    est = SampleNoise(6, 3)
    t = np.arange(20000) * 0.01
    smooth = np.stack([np.sin(0.7 * t + k) for k in range(6)], axis=1)  # a motion much slower than 100 Hz
    prev_u = None
    for k in range(len(t)):
        n = sig * rng.normal(size=6)
        est.add(smooth[k] + n, prev_u)
        prev_u = -K @ (smooth[k] + n)  # the input held from this sample on carries its noise
    assert np.sqrt(np.diag(est.sigma)) == pytest.approx(sig, rel=0.05)
    assert est.c_un == pytest.approx(-K @ np.diag(sig**2), abs=3e-4)


def test_the_removed_noise_terms_are_the_ones_white_noise_adds(clean):
    """E[moments of noisy samples] - moments of clean ones = noise_bias(Σ, C_un), Σ the injected noise."""
    sig = np.array([0.0, 0.0, 0.0, 0.05, 0.05, 0.05])
    noisy = simulate_tracking(A22, B, KB, T=100.0, seed=3, noise=(0.0, 0.05))
    a = _learn(noisy, min_windows=10**9, calm_z=1e9)
    c = _learn(clean, min_windows=10**9, calm_z=1e9)  # the same data as the fixture, simulated once
    # the same windows (the same starts): the differences of their moments are the noise's parts
    assert np.array_equal(a.moments().t0, c.moments().t0)
    dxx = (a.moments().Sxx - c.moments().Sxx).mean(axis=0)
    pred = noise_bias(np.diag(sig**2), np.zeros((3, 6)), a.window)
    # velocity-velocity block: the noise adds T·σ² of variance (first order); the rest averages out
    assert np.diag(dxx)[3:] == pytest.approx(np.diag(pred.Sxx)[3:], rel=0.15)


def test_plain_least_squares_is_biased_by_noise_and_removing_the_noise_terms_reduces_it():
    """Plain least squares on noisy samples (no correction) against the learner's correction, same data."""
    sol = solve_gare(TRUE)
    plain, corrected = [], []
    for seed in (3, 4):
        data = simulate_tracking(A22, B, KB, T=100.0, seed=seed, noise=(0.0, 0.1))
        for on, out in ((False, plain), (True, corrected)):
            lr = _learn(data, noise_correction=on, max_uncertainty=1.0)
            out.append(relative_error(lr.history[-1].P(_Bases), sol.P))
    assert min(plain) > 0.04  # rate noise of 0.1 rad/s biases plain least squares by 5-9 %
    assert np.mean(corrected) < 0.6 * np.mean(plain)  # the first-order terms removed; second order remains


def test_the_calm_gate_refuses_windows_near_a_step_in_the_mean_error():
    gate = CalmGate(games=1, block=2.0, z=3.0, margin=6.0, min_blocks=10)
    rng = np.random.default_rng(1)
    for k in range(12000):  # 120 s; a steady offset appears at 60 s
        t = k * 0.01
        e = 0.01 * rng.normal(size=3) + (np.array([0.2, 0.0, 0.0]) if t >= 60.0 else 0.0)
        gate.observe(0, t, e)
    assert gate.verdict(30.0, 31.0) is True
    assert gate.verdict(58.0, 59.0) is False and gate.verdict(61.0, 62.0) is False
    assert gate.verdict(117.0, 118.0) is None  # its margin reaches past the data: not decidable yet


def test_a_retired_game_stops_holding_back_the_other():
    gate = CalmGate(games=2, min_blocks=5)
    rng = np.random.default_rng(2)
    for k in range(6000):
        gate.observe(0, k * 0.01, 0.01 * rng.normal(size=3))
        if k < 2000:
            gate.observe(1, k * 0.01, 0.01 * rng.normal(size=3))
        if k == 2000:
            gate.retire(1)
    assert gate.complete >= 29 and gate.verdict(45.0, 46.0) is not None


def test_data_that_do_not_determine_the_game_are_not_flown():
    """Coloured noise the samples cannot tell from motion: the two halves of the data disagree, so the
    learner keeps collecting instead of handing over a gain it cannot vouch for."""
    rng = np.random.default_rng(5)
    data = simulate_tracking(A22, B, KB, T=60.0, seed=5)
    slow = np.cumsum(rng.normal(size=(len(data["t"]), 3)), axis=0) * 0.004  # a drifting rate error
    data["yd"] = data["yd"] + slow
    lr = _learn(data, max_retries=0)
    assert lr.gain is None
    assert lr.status in (LearnerStatus.REJECTED, LearnerStatus.COLLECTING, LearnerStatus.NOT_CONVERGED)
    if lr.validations:
        assert "halves" in lr.validations[-1].reason or "residual" in lr.validations[-1].reason


def test_window_weights_integrate_exactly():
    w = WeakWindow(100, 0.01)
    assert w.k.sum() == pytest.approx(w.T, rel=1e-10)  # ∫k = T: a weighted mean in integral units
    assert w.kd.sum() == pytest.approx(0.0, abs=1e-12)  # ∫k' = 0: a stationary noise leaves no trace


def test_axes_layout_round_trips_an_exact_solution():
    sol = solve_gare(TRUE)
    lay = AxesLayout(3)
    theta = lay.pack(sol.P, TRUE.G.T @ sol.P, np.zeros((6, 3)), np.zeros(6))
    P, K, L = lay.gains(theta, Costs.paper())
    assert np.allclose(P, sol.P) and np.allclose(K, sol.K) and np.allclose(L, sol.L)


def test_samples_at_irregular_instants_are_learned_from_by_time_when_their_stamps_are_the_instants():
    # PX4 sends its estimator's samples 8 and 12 ms apart when asked for 100 Hz, now and then 4 and 16 (measured
    # on its SITL: 1886, 1898, 108, 104 of 4000); the reference nodes the controller gives are those of the
    # nominal 10-ms period, computed before the next sample's time is known
    data = simulate_tracking(A22, B, KB, T=100.0, seed=3, pattern=(8, 12) * 9 + (4, 16))
    assert set(np.round(np.diff(data["t"]) * 1000).astype(int)) == {4, 8, 12, 16}
    sol = solve_gare(TRUE)
    cfg = LearnerConfig(v_estimate="model-free")
    stamped = ModelFreeLearner("axes", Costs.paper(), KB, cfg, 0.01)
    stamped.stamped = True
    feed_model_free(stamped, data)
    assert stamped.status is LearnerStatus.LEARNED, stamped.describe()
    assert stamped.dropped_windows == 0
    err = relative_error(stamped.history[-1].P(_Bases), sol.P)
    assert err < 1.5e-5  # measured 6e-6; 2.9e-5 with the nominal period's reference nodes (not retimed)
    # taken as jitter around the nominal period instead, every 16-ms gap restarts the open windows: no 1-s
    # window ever completes (measured: 0 windows, 1500 dropped)
    jitter = ModelFreeLearner("axes", Costs.paper(), KB, cfg, 0.01)
    feed_model_free(jitter, data, work=False)
    assert jitter.windows == 0 and jitter.dropped_windows > 1000


def _learn_offline(data, **settings) -> ModelFreeLearner:
    """All the data first, then policy iteration on every window (no early switch on the first 20 s)."""
    cfg = LearnerConfig(v_estimate="model-free", model_free=ModelFreeSettings(max_uncertainty=1.0, **settings))
    lr = ModelFreeLearner("axes", Costs.paper(), KB, cfg, 0.01, probe_freqs=data["probe_freqs"])
    feed_model_free(lr, data, work=False)
    lr.run_to_completion()
    return lr


def test_instrumental_variables_learn_the_true_game_from_clean_data(clean):
    lr = _learn_offline(clean, estimator="iv")
    assert lr.status is LearnerStatus.LEARNED
    assert relative_error(lr.history[-1].P(_Bases), solve_gare(TRUE).P) < 1e-3
    # the residual reported is that of the measured rows, not of their projection (which IV fits exactly)
    assert lr.history[-1].residual > 1e-9


def test_instrumental_variables_are_less_biased_by_slow_estimator_noise_than_least_squares():
    """An estimator's slow error (Gauss-Markov 0.1 m/s, τ 1 s, on ẏ; its integral, pulled back over
    30 s, on y) is correlated with itself across a 1-s window: the second-difference correction cannot
    see it and least squares is biased. The instruments (the prediction of ξ, u from the exploration
    and the reference) are independent of it. Same data for both."""
    sol = solve_gare(TRUE)
    err = {"ls": [], "iv": []}
    for seed in (3, 4):
        data = simulate_tracking(A22, B, KB, T=100.0, seed=seed, slow=(0.1, 1.0, 30.0))
        for est in err:
            err[est].append(relative_error(_learn_offline(data, estimator=est).history[-1].P(_Bases), sol.P))
    assert min(err["ls"]) > 0.05  # measured 7.5 % and 16.8 %
    assert np.mean(err["iv"]) < 0.85 * np.mean(err["ls"])  # measured 6.1 % and 11.0 %


def test_the_iv_estimator_says_what_it_needs():
    cfg = LearnerConfig(v_estimate="model-free", model_free=ModelFreeSettings(estimator="iv"))
    with pytest.raises(ValueError, match="frequencies of the exploration"):
        ModelFreeLearner("axes", Costs.paper(), KB, cfg, 0.01)
    lr = ModelFreeLearner("axes", Costs.paper(), KB, cfg, 0.01, probe_freqs=np.array([0.5, 1.0]))
    with pytest.raises(ValueError, match="regularly sampled"):
        lr.stamped = True
    with pytest.raises(ValueError, match="'ls' or 'iv'"):
        ModelFreeLearner("axes", Costs.paper(), KB, LearnerConfig(v_estimate="model-free",
                                                                  model_free=ModelFreeSettings(estimator="tls")), 0.01)


def test_with_bridge_lost_a_lost_sample_no_longer_drops_the_open_windows():
    """1 % of the samples never reach the controller (it holds its last input over that tick). By default
    every open window is dropped at each; with ``bridge_lost`` they integrate over the double interval,
    for either estimator (the instruments' record keeps one entry per period: ξ interpolated at the
    nodes of each half)."""
    data = simulate_tracking(A22, B, KB, T=100.0, seed=3, lost=0.01)
    sol = solve_gare(TRUE)
    out = {}
    for est, bridge in (("ls", False), ("ls", True), ("iv", True)):
        lr = _learn_offline(data, bridge_lost=bridge, estimator=est)
        out[est, bridge] = (lr.windows, lr.bridged_samples, relative_error(lr.history[-1].P(_Bases), sol.P))
    assert out["ls", False][1] == 0 and out["ls", True][1] > 50  # measured: 100 lost samples
    assert out["ls", True][0] > 2 * out["ls", False][0]  # measured: 975 windows against 415 (of 991 without losses)
    assert out["iv", True][0] == out["ls", True][0]
    assert all(err < 1e-4 for _, _, err in out.values())  # all exact: measured 3.5e-6, 3.7e-6 and 3.7e-6 (IV)
    # the instruments of bridged windows line up with them: after the opening transient (which no tone
    # predicts), the first stage's windows equal the measured ones on clean data. Measured: 1.2e-4 on
    # average; 9.8e-3 with one record entry for a double interval instead of two (every later window shifted)
    k0 = int(np.searchsorted(data["t"], 10.0))
    late = {k: (v[k0:] if k != "probe_freqs" else v) for k, v in data.items()}
    lr = _learn_offline(late, bridge_lost=True, estimator="iv")
    inst, mom = lr.instruments(), lr.moments()
    mismatch = np.linalg.norm((inst.Sux - mom.Sux).reshape(len(mom), -1), axis=1) / \
        np.linalg.norm(mom.Sux.reshape(len(mom), -1), axis=1)
    assert lr.bridged_samples > 50 and np.mean(mismatch) < 1e-3


def test_an_attempt_that_does_not_settle_is_tried_again_on_more_data_from_the_behaviour_gain(clean):
    """Noisy data too few for policy iteration to settle are not the end of learning: the model-free
    learner collects half as much again (``max_retries`` times) and starts over from K₀. Forced here by
    allowing 2 iterations, too few to converge on any data."""
    cfg = LearnerConfig(v_estimate="model-free", max_iterations=2, model_free=ModelFreeSettings(max_retries=2))
    lr = ModelFreeLearner("axes", Costs.paper(), KB, cfg, 0.01)
    feed_model_free(lr, clean)
    assert lr.status is LearnerStatus.NOT_CONVERGED and lr.retries == 2
    assert len(lr.history) == 6
    starts = lr.history[::2]
    assert [it.step for it in starts] == [1.0, 1.0, 1.0]  # each attempt from K₀ (no warm start from where it was)
    assert starts[1].windows >= 1.5 * starts[0].windows and starts[2].windows >= 1.5 * starts[1].windows
    # without retries left, the first unsettled attempt ends it, as for the nominal-estimate learner
    once = ModelFreeLearner("axes", Costs.paper(), KB, dataclasses.replace(
        cfg, model_free=ModelFreeSettings(max_retries=0)), 0.01)
    feed_model_free(once, clean)
    assert once.status is LearnerStatus.NOT_CONVERGED and len(once.history) == 2


def test_a_critic_that_is_not_positive_definite_is_tried_again_on_more_data_from_the_behaviour_gain(clean, monkeypatch):
    """A critic that is not positive definite (or a saddle point without a positive stage cost) is what
    too few noisy windows also give (ekf-typical, seed 2: 30 % off on the first 210 windows, 1.2 % on
    more). The model-free learner then collects half as much again and starts over from K₀, within
    ``max_retries``; without retries left, the weights are rejected with that reason. Forced here by
    failing the first validation only."""
    import controller.learning.model_free_learner as mfl

    real, calls = mfl.validate_model_free, []

    def first_fails(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        calls.append(1)
        v = real(*args, **kwargs)
        return dataclasses.replace(v, ok=False, reason=mfl.NOT_POSITIVE_DEFINITE) if len(calls) == 1 else v

    monkeypatch.setattr(mfl, "validate_model_free", first_fails)
    lr = _learn(clean)
    assert lr.status is LearnerStatus.LEARNED and lr.retries == 1
    first = lr.validations[0]
    assert first.reason == mfl.NOT_POSITIVE_DEFINITE and first.retry and first.restart
    starts = [it for it in lr.history if it.step == 1.0]  # an attempt from K₀ (no warm start from where it was)
    assert len(starts) == 2 and starts[1].windows >= 1.5 * starts[0].windows
    assert relative_error(lr.history[-1].P(_Bases), solve_gare(TRUE).P) < 1e-3
    calls.clear()
    once = _learn(clean, max_retries=0)
    assert once.status is LearnerStatus.REJECTED and once.validations[-1].reason == mfl.NOT_POSITIVE_DEFINITE


def test_the_instruments_are_computed_off_the_control_thread_and_the_attempt_starts_on_a_fixed_tick(clean, monkeypatch):
    """IV's instruments of a long flight take seconds (0.3-1.3 s each on a 600-s flight here; on the
    control thread they held single ticks for up to 6 s). They are computed on a worker thread while
    the samples keep coming, and the attempt starts ``instrument_lead_s`` of samples after they were
    asked for, however long they took: held back here until 5 samples before that tick, the learning is
    the same to the last bit as with instruments that took no time."""
    import threading

    from controller.learning.instruments import InstrumentRecord
    from controller.learning.irl import GAUSS_NODES

    real_job = InstrumentRecord.job
    held: list[tuple[int, threading.Event, threading.Event]] = []  # (sample asked at, release, finished)

    def held_job(self, n, mom):  # noqa: ANN001, ANN202
        run, go, finished = real_job(self, n, mom), threading.Event(), threading.Event()
        held.append((learner._samples, go, finished))

        def wait_then_run():  # noqa: ANN202
            assert go.wait(60), "never released"
            out = run()
            finished.set()
            return out

        return wait_then_run

    def make():  # noqa: ANN202
        cfg = LearnerConfig(v_estimate="model-free", model_free=ModelFreeSettings(estimator="iv", instrument_lead_s=1.0))
        return ModelFreeLearner("axes", Costs.paper(), KB, cfg, 0.01, probe_freqs=clean["probe_freqs"])

    G, lead, seen = len(GAUSS_NODES), 100, 0

    def feed(lr) -> tuple[list[int], list[int]]:  # noqa: ANN001
        """The samples at which each attempt started iterating, and at which each iteration finished."""
        nonlocal seen
        started_at, done_at, before = [], [], lr.status
        for k in range(len(clean["t"])):
            u_nodes = None if k == 0 else np.repeat(clean["u"][k - 1][None], G, axis=0)
            lr.ingest(clean["t"][k], clean["y"][k], clean["yd"][k], u_nodes, clean["ref"][k], clean["ref_nodes"][k])
            if k % 2 == 0 and lr.work() is not None:
                done_at.append(lr._samples)
            if lr.status is LearnerStatus.ITERATING and before is not LearnerStatus.ITERATING:
                started_at.append(lr._samples)
            before = lr.status
            for asked, go, finished in held:
                if not go.is_set() and lr._samples >= asked + lead - 5:
                    # samples and work went on while the computation was held: no attempt was started
                    assert lr.status is not LearnerStatus.ITERATING and lr.waiting.startswith("computing")
                    go.set()
                    assert finished.wait(60)  # done 5 samples early: the attempt still waits for its tick
                    seen += 1
        return started_at, done_at

    fast = make()
    fast_at = feed(fast)
    monkeypatch.setattr(InstrumentRecord, "job", held_job)
    learner = make()
    learner_at = feed(learner)
    assert seen == len(held) >= 1
    assert fast.status is LearnerStatus.LEARNED and learner.status is LearnerStatus.LEARNED
    assert learner_at == fast_at  # the same ticks
    # each attempt began at the first work() (every other sample) on or after its due sample
    assert [s - asked for s, (asked, _, _) in zip(learner_at[0], held)] in ([lead] * len(held), [lead + 1] * len(held))
    assert [it.windows for it in learner.history] == [it.windows for it in fast.history]
    for a, b in zip(learner.history, fast.history):
        assert np.array_equal(a.Wc, b.Wc) and np.array_equal(a.Wa, b.Wa) and np.array_equal(a.Wd, b.Wd)
    assert relative_error(learner.history[-1].P(_Bases), solve_gare(TRUE).P) < 1e-3
    learner.close()
    fast.close()


def test_jittered_stamps_are_judged_against_the_sampling_clock(clean):
    """Samples every 10 ms whose stamps are up to 4 ms off (ekf-poor's 3-ms jitter, whole ms, as our SITL
    stamps them): judged by the interval from the previous stamp, 23 % of the intervals would look like a
    lost or a repeated sample and drop every open window; judged against the clock, none does."""
    rng = np.random.default_rng(11)
    data = dict(clean)
    data["t"] = clean["t"] + np.clip(np.round(rng.normal(0.0, 3.0, len(clean["t"]))), -4, 4) / 1000.0
    cfg = LearnerConfig(v_estimate="model-free", model_free=ModelFreeSettings(max_uncertainty=1.0))
    lr = ModelFreeLearner("axes", Costs.paper(), KB, cfg, 0.01)
    feed_model_free(lr, data, work=False)
    # only before the clock is locked (its first 50 stamps) is the interval the judge: measured 18 windows
    # dropped then, and 976 kept of the 991 without jitter; judged by the interval throughout, none is kept
    # (2449 dropped)
    assert lr.dropped_windows <= 30 and lr.windows >= 950
    lr.run_to_completion()
    assert relative_error(lr.history[-1].P(_Bases), solve_gare(TRUE).P) < 1e-4  # measured 3.5e-6
