"""FtSensorModel and ForceLowPass, at system level (FixValue and Eval, or in a
Simulator with loggers)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from rcm_drake.sensing.sensor_model import (
    GAMMA_SI_65_5_RANGE,
    GAMMA_SI_65_5_RESOLUTION,
    Burst,
    Dropout,
    ForceLowPass,
    FtSensorModel,
    SensorConfig,
    lowpass_alpha,
    noise_std_from_scatter,
    reading_noise_std,
    sample_index,
)

T = 1e-3
TRUE = np.array([0.2, -0.3, 0.1, 1.5, -2.0, -7.0])  # [torque; force]
RES = np.array(GAMMA_SI_65_5_RESOLUTION)
IDEAL = dict(noise_scale=0.0, resolution=[0.0] * 6, range=[math.inf] * 6)


def gamma(**kwargs) -> SensorConfig:
    """The sensor switched on (SensorConfig's default is off: an ideal sensor)."""
    return SensorConfig(**{"enabled": True, **kwargs})


class _Truth(LeafSystem):
    """The true wrench: ``true`` (6,) or ``true(k)`` at sample k = round(t / T)."""

    def __init__(self, true):
        super().__init__()
        f = true if callable(true) else (lambda k: true)
        self.DeclareVectorOutputPort("y", 6, lambda c, o: o.SetFromVector(np.asarray(
            f(int(round(c.get_time() / T))), dtype=float)))


def _run(sensor, true, n, seed=None):
    """Readings and statuses of n samples at t = k T, logged from a Simulator (so
    the sensor's noise and hold advance as in the closed loop); ``true`` is a (6,)
    input or a function of k; the random state drawn from ``seed`` (default: the
    sensor's config.seed), as the closed loop does."""
    b = DiagramBuilder()
    src = b.AddSystem(_Truth(true))
    b.AddSystem(sensor)
    b.Connect(src.get_output_port(), sensor.ft_wrench_true_input)
    log_y = LogVectorOutput(sensor.ft_wrench_output, b, T)
    log_s = LogVectorOutput(sensor.sensor_status_output, b, T)
    d = b.Build()
    sim = Simulator(d)
    d.SetRandomContext(sim.get_mutable_context(), RandomGenerator(sensor.config.seed if seed is None else seed))
    sim.AdvanceTo((n - 1) * T)
    ctx = sim.get_context()
    return log_y.FindLog(ctx).data().T[:n], log_s.FindLog(ctx).data().T[:n]


def test_defaults_are_the_gamma_si_65_5_switched_off():
    p = SensorConfig()
    np.testing.assert_allclose(p.resolution, [1 / 1333] * 3 + [1 / 80, 1 / 80, 1 / 40])
    np.testing.assert_allclose(p.noise_std, p.resolution)
    assert list(p.range) == [5.0, 5.0, 5.0, 65.0, 65.0, 200.0]
    assert p.noise_scale == 1.0 and not any(p.bias) and not any(p.drift_rate)
    assert not p.enabled  # an ideal sensor unless a scenario switches it on


def test_disabled_is_an_exact_pass_through():
    p = SensorConfig(enabled=False, noise_scale=5.0, bias=[1.0] * 6, drift_rate=[1.0] * 6,
                     dropouts=[Dropout(0.0, 1.0)], nonfinite_bursts=[Burst(0.0, 1.0)])
    sensor = FtSensorModel(p, T)
    rng = np.random.default_rng(3)
    values = [rng.normal(size=6) * 10.0 ** rng.integers(-300, 300, size=6) for _ in range(20)]
    values.append(np.array([1e308, -1e308, 1e-320, -0.0, 1000.0, -500.0]))  # beyond the range too
    ctx = sensor.CreateDefaultContext()
    for k, u in enumerate(values):
        ctx.SetTime(0.01 * k)
        sensor.ft_wrench_true_input.FixValue(ctx, u)
        y = sensor.ft_wrench_output.Eval(ctx)
        assert np.array_equal(y, u) and np.array_equal(np.signbit(y), np.signbit(u))
        np.testing.assert_array_equal(sensor.sensor_status_output.Eval(ctx), [0.0, 0.0, 0.0])
    sensor.ft_wrench_true_input.FixValue(ctx, [np.nan] + [0.0] * 5)
    np.testing.assert_array_equal(sensor.sensor_status_output.Eval(ctx), [0.0, 0.0, 1.0])


@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_noise_std_matches_noise_std_times_scale(scale):
    n = 4000
    sensor = FtSensorModel(gamma(**dict(IDEAL, noise_scale=scale), seed=7), T)
    y, s = _run(sensor, TRUE, n + 1)
    np.testing.assert_array_equal(y[0], TRUE)  # the hold's first sample: no noise yet
    err = y[1:] - TRUE
    expected = np.array(gamma().noise_std) * scale
    np.testing.assert_allclose(err.std(axis=0), expected, rtol=0.1)
    assert np.all(np.abs(err.mean(axis=0)) < 5 * expected / math.sqrt(n))
    assert not s.any()


@pytest.mark.parametrize("scale", [3.0, 1.0, 0.0])
def test_the_noise_a_controller_measures_at_rest_is_the_configured_one(scale):
    """Readings of a constant wrench at rest (noise and the Gamma's quantisation):
    their scatter, floored at resolution / sqrt(12), is the reading's error that
    ``reading_noise_std`` states, within sampling error; without noise the readings
    stand still and the floor is the whole of it; an ideal sensor has none (its
    scatter is round-off)."""
    config = gamma(noise_scale=scale, seed=3)
    y, _ = _run(FtSensorModel(config, T), TRUE, 2001)
    measured = noise_std_from_scatter(y[1:].std(axis=0, ddof=1), config)
    if scale == 0.0:
        assert np.all(y[1:] == y[1])
        np.testing.assert_array_equal(measured, RES / math.sqrt(12.0))
    # 2000 readings: about 1.6 % standard error of a standard deviation
    np.testing.assert_allclose(measured, reading_noise_std(config), rtol=0.07)
    np.testing.assert_array_equal(noise_std_from_scatter(np.full(6, 1e-14), SensorConfig()), np.zeros(6))
    with pytest.raises(ValueError, match="scatter_std_S"):
        noise_std_from_scatter([0.1, 0.1, 0.1, -0.1, 0.1, 0.1], config)


def test_noise_scale_scales_one_realisation_and_zero_disables():
    y1, _ = _run(FtSensorModel(gamma(**dict(IDEAL, noise_scale=1.0)), T), TRUE, 50)
    y2, _ = _run(FtSensorModel(gamma(**dict(IDEAL, noise_scale=2.5)), T), TRUE, 50)
    np.testing.assert_allclose(y2 - TRUE, 2.5 * (y1 - TRUE), rtol=1e-9, atol=1e-15)
    assert np.all(y1[1:] != TRUE)
    y0, _ = _run(FtSensorModel(gamma(**IDEAL), T), TRUE, 50)
    assert FtSensorModel(gamma(**IDEAL), T).num_abstract_states() == 0  # no random source
    np.testing.assert_array_equal(y0, np.tile(TRUE, (50, 1)))


def test_same_seed_same_readings_other_seed_other_readings():
    def readings(seed):
        return _run(FtSensorModel(gamma(seed=seed), T), TRUE, 200)[0]

    a, b, c = readings(11), readings(11), readings(12)
    np.testing.assert_array_equal(a, b)
    assert np.mean(np.any(a != c, axis=1)) > 0.5  # most samples differ
    # The sample index is round(t / period) at the samples, the last sample between
    # them: the held noise sample, with the drift and faults of that index.
    p = gamma(seed=11, drift_rate=[0.0] * 5 + [1.0], dropouts=[Dropout(0.0375, 0.01)])
    b = DiagramBuilder()
    sensor = b.AddSystem(FtSensorModel(p, T))
    sensor_ctx = None
    src = b.AddSystem(_Truth(TRUE))
    b.Connect(src.get_output_port(), sensor.ft_wrench_true_input)
    d = b.Build()
    sim = Simulator(d)
    d.SetRandomContext(sim.get_mutable_context(), RandomGenerator(11))
    sim.AdvanceTo(37 * T)
    sensor_ctx = sensor.GetMyContextFromRoot(sim.get_context())
    at_37 = sensor.ft_wrench_output.Eval(sensor_ctx).copy()
    np.testing.assert_allclose(at_37[:5], a[37][:5], rtol=0, atol=1e-15)  # same noise
    for t in (37 * T + 1e-12, 37 * T - 1e-15, 37.4 * T):  # round-off, or between samples
        sim.get_mutable_context().SetTime(t)
        y = sensor.ft_wrench_output.Eval(sensor_ctx)
        np.testing.assert_array_equal(y[:5], at_37[:5])
        assert abs(y[5] - (at_37[5] + (t - 37 * T))) <= RES[5]  # the drift follows t
        np.testing.assert_array_equal(sensor.sensor_status_output.Eval(sensor_ctx), [0.0, 0.0, 0.0])
    sim.get_mutable_context().SetTime(38 * T)  # sample 38: the dropout
    np.testing.assert_array_equal(sensor.sensor_status_output.Eval(sensor_ctx), [1.0, 0.0, 0.0])
    assert [sample_index(k * 0.1, 0.1) for k in range(1, 50)] == list(range(1, 50))


def test_quantised_to_multiples_of_the_resolution():
    n = 300
    q, _ = _run(FtSensorModel(gamma(seed=5), T), TRUE, n)
    raw, _ = _run(FtSensorModel(gamma(seed=5, resolution=[0.0] * 6), T), TRUE, n)
    steps = q / RES
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-6)
    assert np.all(np.abs(q - raw) <= RES / 2 * (1 + 1e-9))
    assert len(np.unique(q[:, 5])) > 3  # the noise spans several steps
    # One axis without quantisation.
    res = list(RES)
    res[2] = 0.0
    y, _ = _run(FtSensorModel(gamma(seed=5, resolution=res), T), TRUE, n)
    np.testing.assert_array_equal(y[:, 2], raw[:, 2])
    np.testing.assert_array_equal(y[:, 3:], q[:, 3:])


def test_saturation_clips_and_flags():
    sensor = FtSensorModel(gamma(noise_scale=0.0), T)
    ctx = sensor.CreateDefaultContext()
    rng_ = np.array(GAMMA_SI_65_5_RANGE)
    cases = [
        (TRUE, TRUE, 0.0),
        ([0.0, 0.0, 0.0, 80.0, 0.0, 0.0], [0.0, 0.0, 0.0, 65.0, 0.0, 0.0], 1.0),
        ([0.0, 0.0, 0.0, 0.0, 0.0, -250.0], [0.0, 0.0, 0.0, 0.0, 0.0, -200.0], 1.0),
        ([0.0, 6.0, 0.0, 0.0, 0.0, 150.0], [0.0, 5.0, 0.0, 0.0, 0.0, 150.0], 1.0),
        ([0.0] * 3 + [64.9, -64.9, 199.9], [0.0] * 3 + [64.9, -64.9, 199.9], 0.0),
        ([math.inf, -math.inf, 0.0, 1e300, 0.0, 0.0], [5.0, -5.0, 0.0, 65.0, 0.0, 0.0], 1.0),
    ]
    for u, expected, sat in cases:
        sensor.ft_wrench_true_input.FixValue(ctx, u)
        y = sensor.ft_wrench_output.Eval(ctx)
        assert np.all(np.abs(y - expected) <= RES / 2 + 1e-12), (u, y)  # quantised
        assert np.all(np.abs(y) <= rng_)
        np.testing.assert_array_equal(sensor.sensor_status_output.Eval(ctx), [0.0, sat, 0.0])
    # The torque limit is the largest multiple of 1/1333 N m not above 5 N m (= 6665 steps).
    assert sensor.saturation_limit[0] / RES[0] == pytest.approx(6665, abs=1e-9)
    # NaN in: NaN out (on that axis), flagged non-finite; not saturated.
    sensor.ft_wrench_true_input.FixValue(ctx, [0.0, 0.0, np.nan, 0.0, 0.0, 1.0])
    y = sensor.ft_wrench_output.Eval(ctx)
    assert np.isnan(y[2]) and np.isfinite(np.delete(y, 2)).all()
    np.testing.assert_array_equal(sensor.sensor_status_output.Eval(ctx), [0.0, 0.0, 1.0])
    # Infinite range: no clipping.
    free = FtSensorModel(gamma(noise_scale=0.0, resolution=[0.0] * 6, range=[math.inf] * 6), T)
    c2 = free.CreateDefaultContext()
    free.ft_wrench_true_input.FixValue(c2, [1e6] * 6)
    np.testing.assert_array_equal(free.ft_wrench_output.Eval(c2), [1e6] * 6)
    np.testing.assert_array_equal(free.sensor_status_output.Eval(c2), [0.0, 0.0, 0.0])


def _ramp(k):
    return TRUE + 0.01 * k


def test_dropout_holds_the_pre_dropout_reading_for_exactly_its_duration():
    p = gamma(**IDEAL, dropouts=[Dropout(0.1, 0.03), (0.15, 0.005)])
    y, s = _run(FtSensorModel(p, T), _ramp, 200)
    stale = np.flatnonzero(s[:, 0])
    np.testing.assert_array_equal(stale, list(range(100, 130)) + list(range(150, 155)))
    for k in range(100, 130):
        np.testing.assert_array_equal(y[k], _ramp(99))
    for k in range(150, 155):
        np.testing.assert_array_equal(y[k], _ramp(149))
    fresh = np.setdiff1d(np.arange(200), stale)
    np.testing.assert_allclose(y[fresh], np.array([_ramp(k) for k in fresh]), rtol=0, atol=1e-12)
    assert not s[:, 1:].any()


def test_dropout_repeats_the_saturated_flag():
    p = gamma(noise_scale=0.0, dropouts=[Dropout(0.005, 0.005)])
    u = [0.0, 0.0, 0.0, 100.0, 0.0, 0.0]
    y, s = _run(FtSensorModel(p, T), lambda k: u if k < 5 else TRUE, 12)
    np.testing.assert_array_equal(s[5:10], [[1.0, 1.0, 0.0]] * 5)
    np.testing.assert_array_equal(y[5:10, 3], [65.0] * 5)
    np.testing.assert_array_equal(s[10:], [[0.0, 0.0, 0.0]] * 2)


def test_dropout_in_a_simulator_holds_the_last_delivered_sample():
    """Drake's event order (update at t_k, then the logger publishes at t_k)."""

    class Ramp(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("y", 6, lambda c, o: o.SetFromVector(TRUE + 10.0 * c.get_time()))

    b = DiagramBuilder()
    ramp = b.AddSystem(Ramp())
    sensor = b.AddSystem(FtSensorModel(gamma(**IDEAL, dropouts=[Dropout(0.02, 0.01)]), T))
    b.Connect(ramp.get_output_port(), sensor.ft_wrench_true_input)
    log_y = LogVectorOutput(sensor.ft_wrench_output, b, T)
    log_s = LogVectorOutput(sensor.sensor_status_output, b, T)
    d = b.Build()
    sim = Simulator(d)
    sim.AdvanceTo(0.05)
    ctx = sim.get_context()
    t = log_y.FindLog(ctx).sample_times()
    y = log_y.FindLog(ctx).data().T
    s = log_s.FindLog(ctx).data().T
    k = np.round(t / T).astype(int)
    stale_k = np.unique(k[s[:, 0] == 1.0])
    np.testing.assert_array_equal(stale_k, np.arange(20, 30))
    held = y[(k >= 20) & (k < 30)]
    np.testing.assert_allclose(held, np.tile(TRUE + 10.0 * 0.019, (len(held), 1)), atol=1e-12)
    np.testing.assert_allclose(y[k == 30][-1], TRUE + 10.0 * 0.030, atol=1e-12)


def test_burst_gives_nan_and_flags_nonfinite():
    p = gamma(noise_scale=0.0, nonfinite_bursts=[Burst(0.05, 0.01)], dropouts=[Dropout(0.058, 0.01)])
    y, s = _run(FtSensorModel(p, T), _ramp, 80)
    bad = np.flatnonzero(s[:, 2])
    np.testing.assert_array_equal(bad, list(range(50, 60)) + list(range(60, 68)))
    assert np.isnan(y[50:60]).all() and np.isfinite(np.delete(y, range(50, 68), axis=0)).all()
    # A dropout right after the burst repeats what was sent: NaN (flagged stale and non-finite).
    assert np.isnan(y[60:68]).all()
    np.testing.assert_array_equal(np.flatnonzero(s[:, 0]), range(58, 68))


def test_bias_and_linear_drift():
    bias = np.array([0.01, -0.02, 0.03, 0.5, -0.5, 1.0])
    drift = np.array([1e-3, 0.0, -2e-3, 0.1, 0.2, -0.3])
    sensor = FtSensorModel(gamma(**IDEAL, bias=list(bias), drift_rate=list(drift)), T)
    ctx = sensor.CreateDefaultContext()
    sensor.ft_wrench_true_input.FixValue(ctx, TRUE)
    for t in (0.0, 0.25, 1.0, 7.5):
        ctx.SetTime(t)
        np.testing.assert_allclose(sensor.ft_wrench_output.Eval(ctx), TRUE + bias + drift * t, rtol=0, atol=1e-12)


def test_the_noise_is_drawn_per_sample_without_a_table():
    """Drake's RandomSource draws a fresh sample every period, however long the run
    (no table sized to a duration, nothing repeats)."""
    sensor = FtSensorModel(gamma(**dict(IDEAL, noise_scale=1.0), seed=2), T)
    assert sensor.num_abstract_states() == 1  # the RandomSource's generator
    y, _ = _run(sensor, TRUE, 3000)
    assert len(np.unique(y[1:], axis=0)) == 2999


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(noise_std=[0.1] * 5), "noise_std"),
        (dict(noise_std=[-0.1] + [0.1] * 5), "noise_std"),
        (dict(noise_scale=-1.0), "noise_scale"),
        (dict(noise_scale=math.nan), "noise_scale"),
        (dict(bias=[math.nan] * 6), "bias"),
        (dict(drift_rate="fast"), "drift_rate"),
        (dict(resolution=[-1.0] * 6), "resolution"),
        (dict(range=[0.0] * 6), "range"),
        (dict(dropouts=[Dropout(0.1, 0.0)]), "dropouts"),
        (dict(dropouts=[Dropout(-0.1, 0.1)]), "dropouts"),
        (dict(nonfinite_bursts=[(0.1,)]), "nonfinite_bursts"),
        (dict(seed=-1), "seed"),
        (dict(seed=1.5), "seed"),
        (dict(seed=2**32), "seed"),
        (dict(enabled="yes"), "enabled"),
    ],
)
def test_config_validated(kwargs, field):
    with pytest.raises(ValueError, match=field):
        FtSensorModel(gamma(**kwargs), T)


def test_period_validated():
    with pytest.raises(ValueError, match="period"):
        FtSensorModel(gamma(), 0.0)
    with pytest.raises(ValueError, match="period"):
        FtSensorModel(gamma(), math.inf)


_SENSOR = FtSensorModel(gamma(seed=1), T)
_SCTX = _SENSOR.CreateDefaultContext()
_any_float = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=150, deadline=None)
@given(st.lists(_any_float, min_size=6, max_size=6), st.floats(0.0, 1.0))
def test_reading_is_finite_and_in_range_unless_flagged(u, t):
    _SCTX.SetTime(t)
    _SENSOR.ft_wrench_true_input.FixValue(_SCTX, u)
    y = _SENSOR.ft_wrench_output.Eval(_SCTX)
    s = _SENSOR.sensor_status_output.Eval(_SCTX)
    assert np.isfinite(s).all() and set(s.tolist()) <= {0.0, 1.0}
    assert s[2] == (0.0 if np.isfinite(y).all() else 1.0)
    assert s[2] == (0.0 if not np.isnan(u).any() else 1.0)
    fin = np.isfinite(y)
    assert np.all(np.abs(y[fin]) <= np.array(GAMMA_SI_65_5_RANGE)[fin])


# -- ForceLowPass ----------------------------------------------------------------
def _filter(lp, inputs):
    ctx = lp.CreateDefaultContext()
    out = []
    for k, u in enumerate(inputs):
        ctx.SetTime(k * lp.period)
        lp.f_in_input.FixValue(ctx, u)
        out.append(lp.f_out_output.Eval(ctx).copy())
        if lp.num_discrete_state_groups():
            ctx.SetDiscreteState(lp.EvalUniquePeriodicDiscreteUpdate(ctx))
    return np.array(out), ctx


def test_lowpass_step_response():
    fc = 5.0
    lp = ForceLowPass(fc, T)
    alpha = 1.0 - math.exp(-2.0 * math.pi * fc * T)
    assert lp.alpha == pytest.approx(alpha, rel=1e-14)
    y, _ = _filter(lp, [[1.0, -2.0, 0.5]] * 300)
    k = np.arange(1, 301)
    step = 1.0 - (1.0 - alpha) ** k
    np.testing.assert_allclose(y, np.outer(step, [1.0, -2.0, 0.5]), rtol=0, atol=1e-13)
    # The time constant: 1 - 1/e reached after 1/(2 pi fc) = 31.8 ms.
    assert y[30, 0] < 1 - math.exp(-1) < y[32, 0]


def test_lowpass_in_a_simulator_advances_once_per_sample():
    """In a Simulator the filter advances once per sample; the logged k-th output is
    the step response's (k+1)-th value (the first output, at t = 0, is alpha)."""
    from pydrake.systems.primitives import ConstantVectorSource

    fc = 5.0
    b = DiagramBuilder()
    src = b.AddSystem(ConstantVectorSource(np.array([1.0, 2.0, 3.0])))
    lp = b.AddSystem(ForceLowPass(fc, T))
    b.Connect(src.get_output_port(), lp.f_in_input)
    log = LogVectorOutput(lp.f_out_output, b, T)
    sim = Simulator(b.Build())
    sim.AdvanceTo(0.1)
    data = log.FindLog(sim.get_context())
    t, y = data.sample_times(), data.data().T
    k = np.round(t / T)
    a = lowpass_alpha(fc, T)
    np.testing.assert_allclose(y, np.outer(1 - (1 - a) ** (k + 1), [1.0, 2.0, 3.0]), rtol=1e-12)


def test_lowpass_is_a_discrete_linear_system_of_the_control_period():
    """Drake's LinearSystem, updated every period from t = 0, no continuous state:
    y = (1 - a) x + a u, x_next = y (the exact discretisation)."""
    from pydrake.systems.primitives import LinearSystem

    lp = ForceLowPass(5.0, 2e-3)
    inner = lp.GetSubsystemByName("lowpass")
    assert isinstance(inner, LinearSystem) and inner.time_period() == 2e-3
    a = lp.alpha
    np.testing.assert_allclose(inner.A(), (1 - a) * np.eye(3), rtol=1e-15)
    np.testing.assert_allclose(inner.B(), a * np.eye(3), rtol=1e-15)
    np.testing.assert_allclose(inner.C(), (1 - a) * np.eye(3), rtol=1e-15)
    np.testing.assert_allclose(inner.D(), a * np.eye(3), rtol=1e-15)
    attribute = lp.GetUniquePeriodicDiscreteUpdateAttribute()
    assert attribute.period_sec() == 2e-3 and attribute.offset_sec() == 0.0
    assert lp.CreateDefaultContext().num_continuous_states() == 0


def test_lowpass_gain_at_the_cutoff_is_minus_3_db():
    fc = 10.0
    lp = ForceLowPass(fc, T, size=1)
    t = np.arange(0, 1.0, T)
    u = np.sin(2 * np.pi * fc * t)
    y, _ = _filter(lp, u.reshape(-1, 1))
    steady = t >= 0.3  # 19 time constants
    A = np.column_stack([np.sin(2 * np.pi * fc * t[steady]), np.cos(2 * np.pi * fc * t[steady])])
    coef, *_ = np.linalg.lstsq(A, y[steady, 0], rcond=None)
    gain = math.hypot(*coef)
    assert gain == pytest.approx(1 / math.sqrt(2), rel=0.05)
    # Lag about 45 degrees.
    assert math.degrees(math.atan2(-coef[1], coef[0])) == pytest.approx(45.0, abs=5.0)
    # A decade below, almost unity gain; a decade above, about 1/10.
    for f, expected in ((1.0, 0.995), (100.0, 0.1)):
        u = np.sin(2 * np.pi * f * t)
        y, _ = _filter(lp, u.reshape(-1, 1))
        assert np.abs(y[steady, 0]).max() == pytest.approx(expected, rel=0.1)


@pytest.mark.parametrize("fc", [0.0, math.inf])
def test_lowpass_pass_through(fc):
    lp = ForceLowPass(fc, T)
    assert lp.num_discrete_state_groups() == 0 and lp.alpha == 1.0
    u = [[0.1, -0.2, 1e300], [np.nan, 3.0, -0.0]]
    y, _ = _filter(lp, u)
    np.testing.assert_array_equal(y, np.array(u))
    assert lowpass_alpha(fc, T) == 1.0


def test_lowpass_initial_state_and_validation():
    lp = ForceLowPass(5.0, T, size=2, initial=[1.0, -1.0])
    y, _ = _filter(lp, [[1.0, -1.0]] * 3)
    np.testing.assert_array_equal(y, [[1.0, -1.0]] * 3)
    assert lp.f_out_output.size() == 2 and lp.f_in_input.get_name() == "f_in_W"
    with pytest.raises(ValueError, match="cutoff_hz"):
        ForceLowPass(-1.0, T)
    with pytest.raises(ValueError, match="cutoff_hz"):
        ForceLowPass(math.nan, T)
    with pytest.raises(ValueError, match="period"):
        ForceLowPass(5.0, -T)
    with pytest.raises(ValueError, match="size"):
        ForceLowPass(5.0, T, size=0)
    with pytest.raises(ValueError, match="initial"):
        ForceLowPass(5.0, T, initial=[0.0, 0.0])


def test_config_loads_from_yaml():
    from pydrake.common.yaml import yaml_load_typed

    p = yaml_load_typed(schema=SensorConfig, data="""
enabled: true
noise_scale: 2.0
range: [.inf, 5, 5, 65, 65, 200]
dropouts: [{start_s: 1.0, duration_s: 0.05}]
nonfinite_bursts: [{start_s: 2.0, duration_s: 0.01}]
""")
    assert p.dropouts == [Dropout(1.0, 0.05)] and p.nonfinite_bursts == [Burst(2.0, 0.01)]
    assert p.noise_scale == 2.0 and p.range[0] == math.inf and p.resolution == SensorConfig().resolution
    FtSensorModel(p, T)
