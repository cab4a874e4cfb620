"""The trocar and wall observer at system level: its input ports fixed to a known
scene (a trocar moving on a known sine behind a wall of known stiffness, the RCM
following the observer's own excitation), advanced alone in a Simulator."""
import math

import numpy as np
from pydrake.systems.analysis import Simulator

from rcm_drake.control.laws.hybrid.kalman import ca_model, force_measurement, kf_update, lateral_basis
from rcm_drake.control.laws.hybrid.observer import OBSERVER_STATUS_NAMES, ObserverConfig, TrocarObserver
from rcm_drake.control.laws.hybrid.wall_identification import butterworth_highpass_sos, sos_step

T = 0.001
X0 = np.array([0.55, 0.0, 0.30])  # registered trocar position
N0 = np.array([0.15, 0.0, -1.0]) / np.linalg.norm([0.15, 0.0, -1.0])  # shaft axis
L = 0.4
ETA = 0.25
STATUS = {name: i for i, name in enumerate(OBSERVER_STATUS_NAMES)}


class Scene:
    """The trocar at X0 + A sin(w t) u (u lateral), a wall f = P (K (x_T - x_c) +
    B (v_T - v_c)), the shaft's RCM point x_c following the trocar 20 ms late (as a
    tracking controller would) plus the observer's excitation, optional seeded force
    noise."""

    def __init__(self, K=500.0, B=5.0, A=0.005, f_hz=0.25, noise=0.0, K_after=None, t_step=None):
        self.K, self.B, self.A, self.w = K, B, A, 2 * math.pi * f_hz
        self.u = np.cross(N0, [0.0, 1.0, 0.0])
        self.u /= np.linalg.norm(self.u)
        self.noise, self.rng = noise, np.random.default_rng(3)
        self.K_after, self.t_step = K_after, t_step

    def trocar(self, t):
        t = max(t, 0.0)
        return (X0 + self.A * math.sin(self.w * t) * self.u,
                self.A * self.w * math.cos(self.w * t) * self.u)

    def force(self, t, x_c, v_c):
        K = self.K_after if self.t_step is not None and t >= self.t_step else self.K
        x_T, v_T = self.trocar(t)
        f = K * (x_T - x_c) + self.B * (v_T - v_c)
        f -= (f @ N0) * N0
        return f + self.noise * self.rng.standard_normal(3)


def fix(obs, context, f, x_c, case=1.0, held=0.0, gamma=ETA):
    d = L * N0
    values = dict(f_rcm_hat_W=f, d_ins_W=d, x_ee_W=x_c - ETA * d, eta=[ETA], case=[case],
                  gamma_hat=[gamma], estimate_held=[held], x_rcm_W=x_c,
                  lateral_force=[np.linalg.norm(f - (f @ N0) * N0)],
                  x_trocar_measured_W=np.zeros(3), v_trocar_measured_W=np.zeros(3))
    for name, value in values.items():
        obs.GetInputPort(name).FixValue(context, np.asarray(value, float))


def run(scene, seconds, config=None, force=None, on_step=None):
    """Advance the observer alone in a Simulator, re-fixing its inputs every period from
    the scene; returns (observer, context, samples)."""
    obs = TrocarObserver(config or ObserverConfig(), X0, N0, T)
    context = obs.CreateDefaultContext()
    sim = Simulator(obs, context)
    x_prev = X0.copy()
    samples = []
    for k in range(int(round(seconds / T))):
        t = k * T
        fix(obs, context, np.zeros(3), X0)  # d_ins first: the excitation depends on it
        x_c = scene.trocar(t - 0.02)[0] + obs.GetOutputPort("x_excitation_W").Eval(context)
        v_c = (x_c - x_prev) / T
        f = scene.force(t, x_c, v_c) if force is None else force(t, x_c, v_c)
        fix(obs, context, f, x_c, **(on_step(t) if on_step else {}))
        x_prev = x_c
        # to half a period past t: exactly the update at t, with these inputs (advancing
        # to t + T would round to one side of the next update time or the other)
        sim.AdvanceTo(t + T / 2)
        samples.append(dict(  # the estimate from the inputs at t
            t=t, x_hat=obs.GetOutputPort("x_trocar_hat_W").Eval(context).copy(),
            v_hat=obs.GetOutputPort("v_trocar_hat_W").Eval(context).copy(),
            K=obs.GetOutputPort("K_env_hat").Eval(context)[0],
            B=obs.GetOutputPort("B_env_hat").Eval(context)[0],
            status=obs.GetOutputPort("observer_status").Eval(context).copy(),
            var=obs.GetOutputPort("trocar_position_variance").Eval(context).copy()))
    return obs, context, samples


def lateral_error(scene, sample):
    x_T, _ = scene.trocar(sample["t"])
    e = x_T - sample["x_hat"]
    return np.linalg.norm(e - (e @ N0) * N0)


def test_equations_kalman_measurement_and_filters():
    # force_measurement: y = H s for the wall model (no filter)
    E = lateral_basis(N0, np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(E.T @ E, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(E.T @ N0, 0, atol=1e-15)
    x_T, v_T, x_c, v_c = X0 + [1e-3, 2e-3, 0], np.array([0.01, 0, 0.002]), X0, np.array([0, 0.003, 0])
    f = 500 * (x_T - x_c) + 5 * (v_T - v_c)
    y, H = force_measurement(f, x_c, v_c, E, 500.0, 5.0)
    np.testing.assert_allclose(y, H @ np.concatenate((x_T, v_T, np.zeros(3))), rtol=1e-12)
    # the Kalman update of a perfectly known measurement returns it
    F, Q = ca_model(T, 1.0)
    s, P, _, _ = kf_update(np.zeros(9), np.eye(9), y, H, 1e-12 * np.eye(2))
    np.testing.assert_allclose(H @ s, y, rtol=1e-9)
    assert np.all(np.linalg.eigvalsh(P) > -1e-12)
    np.testing.assert_allclose(F[:3, 3:6], T * np.eye(3))
    # the 4th-order high-pass: unit gain far above, -24 dB/octave below the cut-off
    sos = butterworth_highpass_sos(3.0, T, 4)
    for f_hz, gain in ((30.0, 1.0), (3.0, 1 / math.sqrt(2)), (0.75, (0.75 / 3.0) ** 4)):
        z = np.zeros((2, 2, 1))
        t = np.arange(0, 20 / f_hz + 2.0, T)
        out = np.array([sos_step(sos, z, np.array([math.sin(2 * math.pi * f_hz * ti)]))[0] for ti in t])
        assert abs(np.max(np.abs(out[-int(2 / f_hz / T):])) - gain) < 0.05 * gain + 1e-4, f_hz


def test_converges_on_a_known_sine_with_a_known_wall():
    """Trocar 5 mm sine at 0.25 Hz, K_env 500 N/m, B_env 5 N s/m, force noise at the
    ATI Gamma level; the observer starts from a wrong guess K = 250."""
    scene = Scene(noise=0.0125)
    _, _, out = run(scene, 5.0, ObserverConfig(K_env_initial=250.0))
    last = [s for s in out if s["t"] > 4.0]
    assert max(lateral_error(scene, s) for s in last) < 30e-6  # m
    assert all(abs(s["K"] - 500.0) < 0.1 * 500.0 for s in last), last[-1]["K"]
    assert abs(last[-1]["B"] - 5.0) < 2.0
    v_err = max(np.linalg.norm((scene.trocar(s["t"])[1] - s["v_hat"]) - ((scene.trocar(s["t"])[1] - s["v_hat"]) @ N0) * N0)
                for s in last)
    assert v_err < 2e-3  # m/s, of a peak 7.9 mm/s
    # it reports its confidence: a small lateral covariance, a small K standard error
    assert last[-1]["status"][STATUS["position_std_m"]] < 20e-6
    assert 0 < last[-1]["status"][STATUS["K_env_std"]] < 0.1 * 500
    assert all(s["status"][STATUS["informative"]] == 1.0 for s in last)
    assert np.mean([s["status"][STATUS["wall_updating"]] for s in last]) > 0.9


def test_holds_the_wall_estimate_on_zero_force():
    scene = Scene(A=0.0)
    _, context, out = run(scene, 1.0, ObserverConfig(K_env_initial=700.0, B_env_initial=3.0),
                          force=lambda t, x_c, v_c: np.zeros(3))
    assert all(s["K"] == 700.0 and s["B"] == 3.0 for s in out)
    assert all(s["status"][STATUS["wall_updating"]] == 0.0 for s in out)
    assert all(s["status"][STATUS["response_N"]] == 0.0 for s in out)
    # zero force: the trocar is where the shaft is (within the excitation), and stays
    assert max(np.linalg.norm(s["x_hat"] - X0) for s in out) < 30e-6
    assert np.linalg.norm(out[-1]["v_hat"]) < 1e-3


def test_bounded_on_non_finite_input_and_recovers():
    """A NaN burst and a hold: the estimate stays finite and bounded and recovers. The
    observer starts from its generic first guess of the wall (ObserverConfig's, not the
    scene's 500 N/m); the burst at 1 s restarts the wall identification before it had
    taken, so the position estimate is back within 30 um once the wall is identified
    again (~3 s), not before (36 um at 2.2-2.5 s on the guessed wall)."""
    scene = Scene()
    assert ObserverConfig().K_env_initial != scene.K
    bad = (1.0, 1.3)

    def force(t, x_c, v_c):
        return np.full(3, np.nan) if bad[0] <= t < bad[1] else scene.force(t, x_c, v_c)

    def flags(t):  # the estimator flags its own hold for a while too
        return dict(held=1.0) if 1.5 <= t < 1.6 else {}

    _, _, out = run(scene, 4.0, force=force, on_step=flags)
    for s in out:
        assert np.all(np.isfinite(s["x_hat"])) and np.all(np.isfinite(s["v_hat"]))
        assert math.isfinite(s["K"]) and np.all(np.isfinite(s["var"]))
    during = [s for s in out if bad[0] <= s["t"] < bad[1] or 1.5 <= s["t"] < 1.6]
    assert all(s["status"][STATUS["informative"]] == 0.0 for s in during)
    # it says so: the confidence drops while it holds, and stays bounded
    assert during[-1]["var"][0] > 10 * out[990]["var"][0]  # out[990]: t = 0.99 s
    assert max(s["var"][0] for s in out) <= ObserverConfig().max_position_std_m ** 2 * 1.0001
    assert max(lateral_error(scene, s) for s in during) < 5e-3
    after = [s for s in out if s["t"] > 3.5]
    assert all(abs(s["K"] - scene.K) < 0.1 * scene.K for s in after)  # identified again
    assert max(lateral_error(scene, s) for s in after) < 30e-6


def test_reconverges_when_the_wall_stiffens():
    """From the generic first guess to 500 N/m, then to 1000 N/m after a step at 3.5 s
    (the first identification takes ~2-3 s from the guess)."""
    scene = Scene(K=500.0, K_after=1000.0, t_step=3.5, noise=0.0125)
    _, _, out = run(scene, 8.0)
    before = [s for s in out if 3.0 < s["t"] < 3.5]
    assert all(abs(s["K"] - 500.0) < 50.0 for s in before)
    after = [s for s in out if s["t"] > 7.5]
    assert all(abs(s["K"] - 1000.0) < 100.0 for s in after), after[-1]["K"]
    assert max(lateral_error(scene, s) for s in after) < 30e-6
