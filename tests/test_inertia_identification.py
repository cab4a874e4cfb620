"""The payload's rotational inertia from a wrist excitation
(rcm_drake.sensing.inertia_identification, the data run in rcm_drake.sim.identification):
the smoothing, the regressor, the fit against the plant's true inertia (Drake's
CalcSpatialInertia of the payload bodies) and its use by the estimator."""
import dataclasses
import math

import numpy as np
import pytest

from rcm_drake.core.checks import ScenarioError
from rcm_drake.plant.station import RcmStation
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario, station_config
from rcm_drake.sensing.inertia_identification import (
    InertiaExcitationConfig,
    inertia_regressor,
    savitzky_golay,
    validate_inertia_excitation_config,
    wrist_excitation,
)
from rcm_drake.sim.controller import make_blocks
from rcm_drake.sim.identification import identify, identify_inertia, true_inertia_cm_S

NOISE = ["sensor.enabled=true", "sensor.noise_scale=1.0", "sensor.seed=1",
         "sensor.bias=[0.01, -0.02, 0.005, 0.3, -0.2, 0.5]"]


def test_savitzky_golay_is_exact_on_a_cubic_and_leaves_the_ends_undefined():
    h = 1e-3
    t = np.arange(200) * h
    x = 2.0 - 3.0 * t + 5.0 * t**2 - 7.0 * t**3
    for deriv, exact in ((0, x), (1, -3.0 + 10.0 * t - 21.0 * t**2), (2, 10.0 - 42.0 * t)):
        y = savitzky_golay(x, 21, deriv, h)
        assert np.all(np.isnan(y[:10])) and np.all(np.isnan(y[-10:]))
        assert np.allclose(y[10:-10], exact[10:-10], rtol=0, atol=1e-6 * (1 + np.abs(exact).max()))


def test_regressor_is_euler_s_moment():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    I = A @ A.T + np.eye(3)
    theta = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    w, al = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    Y = inertia_regressor(w, al)
    expected = al @ I.T + np.cross(w, w @ I.T)
    assert np.allclose(Y @ theta, expected, atol=1e-12)


def test_excitation_moves_only_the_wrist_and_fades_in_and_out():
    c = InertiaExcitationConfig()
    t, p, pdot = wrist_excitation(c, 7, 1e-3)
    assert np.all(p[:, :4] == 0) and np.all(pdot[:, :4] == 0)
    assert np.allclose(p[0], 0) and np.abs(p[-1]).max() < 1e-4
    assert 0.5 * c.amplitude_rad < np.abs(p[:, 4:]).max() <= 1.5 * c.amplitude_rad
    # the rates are the positions' derivative
    assert np.allclose(np.gradient(p[:, 4:], 1e-3, axis=0)[1:-1], pdot[1:-1, 4:], atol=2e-3)


@pytest.mark.parametrize("field, value", [("source", "exact"), ("amplitude_rad", 0.5),
                                          ("frequencies_hz", [1.0, 1.0, 2.0]), ("smoothing_s", 0.0),
                                          ("duration_s", 1.2)])
def test_bad_settings_name_the_field(field, value):
    c = dataclasses.replace(InertiaExcitationConfig(), **{field: value})
    with pytest.raises(ScenarioError, match=f"payload.inertia.{field}"):
        validate_inertia_excitation_config(c)


@pytest.fixture(scope="module")
def iiwa():
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=NOISE)
    station = RcmStation(station_config(s))
    static = identify(s.payload, s.sensor, s.control_period_s, station)[0]
    return s, station, static


def _error(I, truth):
    return float(np.linalg.norm(I - truth) / np.linalg.norm(truth))


def test_the_fit_finds_the_plant_s_inertia_under_gamma_noise(iiwa):
    """1 x Gamma noise, quantised positions, 1 ms: within 2 % of Drake's inertia of the
    payload bodies; the model-free sanity (positive moments) holds; the reading's
    noise explains the residual to within the smoothing's bias (chi2/dof < 50)."""
    s, station, static = iiwa
    truth = true_inertia_cm_S(station)
    fit = identify_inertia(s.payload, s.sensor, s.controller_inputs, s.control_period_s, station, static)
    assert fit.physically_valid
    assert _error(fit.I_cm_S, truth) < 0.02
    assert np.allclose(np.linalg.eigvalsh(fit.I_cm_S), np.linalg.eigvalsh(truth), rtol=0.02)
    assert fit.chi2_per_dof < 50


def test_the_fit_follows_a_changed_payload(iiwa):
    """The instrument made 40 % heavier (its inertia with it): the fit moves with the
    plant's truth, not toward the model it started from."""
    s, _, _ = iiwa
    heavy = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml",
                          overrides=NOISE + [f"instrument.mass_kg={1.4 * s.instrument.mass_kg}"])
    station = RcmStation(station_config(heavy))
    static = identify(heavy.payload, heavy.sensor, heavy.control_period_s, station)[0]
    fit = identify_inertia(heavy.payload, heavy.sensor, heavy.controller_inputs, heavy.control_period_s,
                           station, static)
    truth = true_inertia_cm_S(station)
    assert _error(fit.I_cm_S, truth) < 0.02
    assert _error(fit.I_cm_S, true_inertia_cm_S(iiwa[1])) > 0.1


def test_at_a_5_ms_period(iiwa):
    s, station, static = iiwa
    slow = dataclasses.replace(s, control_period_s=0.005)
    fit = identify_inertia(slow.payload, slow.sensor, slow.controller_inputs, 0.005, station, static)
    assert _error(fit.I_cm_S, true_inertia_cm_S(station)) < 0.03


def test_the_estimator_gets_the_identified_inertia_and_model_is_an_explicit_choice():
    s = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=NOISE)
    station = RcmStation(station_config(s))
    truth = true_inertia_cm_S(station)
    identified = make_blocks(s, station)["estimator"].payload_inertia_cm_S
    assert 0 < _error(identified, truth) < 0.02
    m = load_scenario(DIAGRAMS_DIR / "breathing_iiwa.yaml", overrides=NOISE + ["payload.inertia.source=model"])
    model = make_blocks(m, station)["estimator"].payload_inertia_cm_S
    assert _error(model, truth) < 1e-9
    assert math.isfinite(_error(identified, model))
