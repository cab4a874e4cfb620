"""A realistic 6-axis F/T sensor between the station's ideal reading and the
estimator, and a first-order low-pass for force signals.

``FtSensorModel`` turns the ideal wrench ``ft_wrench_S`` of the station (the weld
reaction, see docs/conventions.md) into what an ATI Gamma would deliver: bias,
linear drift, Gaussian noise, quantisation, saturation, and two injected faults
(stale samples during a dropout, NaN during a non-finite burst).

``ForceLowPass`` is a first-order discrete low-pass (Drake's LinearSystem), exact
discretisation of ``tau dy/dt = u - y`` with a zero-order-hold input.

Default figures (ATI Gamma, the SI-65-5 calibration):
  - resolution 1/80 N (Fx, Fy), 1/40 N (Fz), 1/1333 N m (Tx, Ty, Tz): the resolution
    ATI publishes for this calibration in its Gamma F/T sensor datasheet, as
    recalled (not re-checked against the datasheet);
  - noise standard deviation = one resolution step per axis (an assumption: the
    resolution ATI quotes is of the order of the sensor's noise floor);
  - sensing range +-65 N (Fx, Fy), +-200 N (Fz), +-5 N m (torques): the SI-65-5
    calibration's rated range (ATI's datasheet);
  - bias 0 and drift 0 (a sensor tared just before the run; the thermal drift of
    silicon gauges over a run of seconds is below one resolution step; assumption).
"""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common import RandomDistribution
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Demultiplexer, LinearSystem, PassThrough, RandomSource, ZeroOrderHold

from rcm_drake.core.checks import bad, boolean, integer, is_number, nonneg, positive, sample_period, vec
from rcm_drake.core.per_step import all_finite, sample_index
from rcm_drake.core.tick_timing import plant_callback

__all__ = [
    "Dropout",
    "Burst",
    "SensorConfig",
    "validate_sensor_config",
    "FilterConfig",
    "validate_filter_config",
    "FtSensorModel",
    "FtReadout",
    "ForceLowPass",
    "SENSOR_STATUS_NAMES",
    "GAMMA_SI_65_5_RESOLUTION",
    "GAMMA_SI_65_5_RANGE",
    "lowpass_alpha",
    "sample_index",
    "reading_noise_std",
    "noise_std_from_scatter",
]

#: Layout of the ``sensor_status`` output.
SENSOR_STATUS_NAMES = ("sensor_stale", "sensor_saturated", "sensor_nonfinite")

#: ATI Gamma SI-65-5, [Tx, Ty, Tz (N m); Fx, Fy, Fz (N)] (Drake's SpatialForce order).
GAMMA_SI_65_5_RESOLUTION = (1.0 / 1333.0,) * 3 + (1.0 / 80.0, 1.0 / 80.0, 1.0 / 40.0)
GAMMA_SI_65_5_RANGE = (5.0, 5.0, 5.0, 65.0, 65.0, 200.0)


@dataclass
class Dropout:
    """The sensor repeats its last delivered sample on ``[start_s, start_s + duration_s)``."""

    start_s: float = 0.0
    duration_s: float = 0.0


@dataclass
class Burst:
    """The reading is NaN on ``[start_s, start_s + duration_s)`` (fault injection)."""

    start_s: float = 0.0
    duration_s: float = 0.0


@dataclass
class SensorConfig:
    """Settings of :class:`FtSensorModel` (scenario key ``sensor``). Six-vectors are
    ``[torque (N m) x3; force (N) x3]`` in the sensor frame S. Defaults: an ATI Gamma
    SI-65-5 (see the module docstring), switched off.

    enabled: False (default): an ideal sensor; the block passes the true wrench
        through exactly (and a scenario leaves it out of the loop). True: the figures
        below.
    noise_std: standard deviation of the white Gaussian noise per axis at
        ``noise_scale = 1`` (default: one resolution step).
    noise_scale: multiplier of ``noise_std`` (>= 0; 0 disables the noise). The same
        seed gives the same noise realisation scaled, whatever the scale.
    bias: constant offset added to the reading.
    drift_rate: LINEAR drift, per second: the reading gains ``drift_rate * t``.
    resolution: quantisation step per axis (the reading is a multiple of it; 0
        disables quantisation on that axis).
    range: saturation limit per axis (> 0; ``.inf`` disables): the reading is clipped
        to +-range (to the largest multiple of the resolution not above it).
    dropouts: list of :class:`Dropout` (or ``(start_s, duration_s)`` pairs).
    nonfinite_bursts: list of :class:`Burst` (or ``(start_s, duration_s)`` pairs).
    seed: seed (an integer in [0, 2^32 - 1]) of the run's random generator, which
        draws the noise (Drake's RandomGenerator through SetRandomContext, see
        FtSensorModel).
    """

    noise_std: list[float] = field(default_factory=lambda: list(GAMMA_SI_65_5_RESOLUTION))
    noise_scale: float = 1.0
    bias: list[float] = field(default_factory=lambda: [0.0] * 6)
    drift_rate: list[float] = field(default_factory=lambda: [0.0] * 6)
    resolution: list[float] = field(default_factory=lambda: list(GAMMA_SI_65_5_RESOLUTION))
    range: list[float] = field(default_factory=lambda: list(GAMMA_SI_65_5_RANGE))
    dropouts: list[Dropout] = field(default_factory=list)
    nonfinite_bursts: list[Burst] = field(default_factory=list)
    seed: int = 0
    enabled: bool = False


def _interval(item):
    """(start_s, duration_s) of a Dropout / Burst or a pair; None if neither."""
    if isinstance(item, (Dropout, Burst)):
        return item.start_s, item.duration_s
    try:
        start, dur = item
    except (TypeError, ValueError):
        return None
    return start, dur


def validate_sensor_config(config: SensorConfig, where: str = "sensor") -> None:
    """Raise ScenarioError naming ``where.<field>`` and the allowed values."""
    boolean(f"{where}.enabled", config.enabled)
    integer(f"{where}.seed", config.seed, 0, 2**32 - 1)
    nonneg(f"{where}.noise_scale", config.noise_scale)
    six = "[torque x3; force x3]"
    vec(f"{where}.noise_std", config.noise_std, 6, lo=0.0, what=six)
    vec(f"{where}.bias", config.bias, 6, what=six)
    vec(f"{where}.drift_rate", config.drift_rate, 6, what=six)
    vec(f"{where}.resolution", config.resolution, 6, lo=0.0, what=six)
    vec(f"{where}.range", config.range, 6, lo=0.0, strict=True, allow_inf=True, what=six)
    for name in ("dropouts", "nonfinite_bursts"):
        items = getattr(config, name)
        if not isinstance(items, (list, tuple)):
            bad(f"{where}.{name}", items, "a list of {start_s, duration_s}")
        for i, item in enumerate(items):
            pair = _interval(item)
            if pair is None:
                bad(f"{where}.{name}[{i}]", item, "{start_s, duration_s} (or a pair)")
            nonneg(f"{where}.{name}[{i}].start_s", pair[0])
            positive(f"{where}.{name}[{i}].duration_s", pair[1])


def _six(p, name):
    """A validated six-vector field as a numpy array."""
    return np.asarray(getattr(p, name), dtype=float).reshape(-1).copy()


def _intervals(p, name, period):
    """[(k_start, k_end)] sample-index intervals of the (validated) dropouts or bursts."""
    out = []
    for item in getattr(p, name):
        start, dur = map(float, _interval(item))
        out.append((int(round(start / period)), int(round((start + dur) / period))))
    return out


@dataclass
class FilterConfig:
    """The first-order low-pass on the RCM force estimate before the RCM law (and the
    supervisor), :class:`ForceLowPass` (scenario key ``filter``). cutoff_hz (>= 0): 0 or
    .inf: no filter. ``case2_noise_matched`` (true): in case 2 the cutoff is lowered so
    that the filtered case-2 estimate keeps the case-1 estimate's noise
    (rcm_drake.control.force_filter; the same cutoff with an ideal sensor, or with a law
    that declines it, as the hybrid law does); false: one cutoff in both cases."""

    cutoff_hz: float = 0.0
    case2_noise_matched: bool = True


def validate_filter_config(config: FilterConfig, where: str = "filter") -> None:
    """Raise ScenarioError naming ``where.cutoff_hz`` and the allowed values."""
    if not (is_number(config.cutoff_hz) and config.cutoff_hz >= 0):
        bad(f"{where}.cutoff_hz", config.cutoff_hz, "a number >= 0 (0 or .inf: no filter)")
    boolean(f"{where}.case2_noise_matched", config.case2_noise_matched)


_NAN6 = [math.nan] * 6


class FtSensorModel(Diagram):
    """An ATI-Gamma-like F/T sensor: ``ft_wrench_true_S`` -> ``ft_wrench_S``.

    Construction: ``FtSensorModel(config=None, period=1e-3)``, a :class:`SensorConfig`
    (its default: disabled, a pass-through); ``period`` is the sample period (s).

    Input ``ft_wrench_true_S`` (6, ``[torque; force]``, docs/conventions.md).
    Outputs (direct feedthrough, no delay):
      ``ft_wrench_S`` (6): the measured reading. With ``k = sample_index(t, period)``
        (``round(t / period)`` at the sample instants; the last sample between them):
        ``saturate(quantise(true + bias + drift_rate t + noise_scale noise_std n[k]))``,
        n[k] standard normal; during a dropout the last delivered reading (the one
        of sample k_start - 1) is repeated; during a non-finite burst it is NaN (a
        burst wins over a dropout).
      ``sensor_status`` (3): ``[stale, saturated, nonfinite]`` (SENSOR_STATUS_NAMES):
        stale 1.0 during a dropout; saturated 1.0 if any axis of the reading is at
        its limit (clipped; a repeated sample keeps its flag); nonfinite 1.0 if any
        component of the reading is non-finite. A NaN true wrench gives a NaN
        reading; +-inf saturates (unless the range is inf).
    Dropouts and bursts cover the samples ``round(start/period) <= k <
    round((start + duration)/period)``.

    Inside (a Diagram): the noise n is Drake's: a ``RandomSource`` (Gaussian, one
    sample per period, 6) held by a ``ZeroOrderHold`` ``noise_hold`` (so the sample
    of tick k is the one both the controller and a logger see at t_k; its initial
    value is zero: the sample at t = 0 has no noise); its realisation comes from
    the context's random state: seed it with
    ``SetRandomContext(context, RandomGenerator(seed))`` (the closed loop does it
    with ``sensor.seed``, rcm_drake.sim.closed_loop.seed_context). A Python
    ``FtReadout`` adds bias, drift and noise, quantises, saturates and applies the
    faults, producing ``[reading; status]`` that a ``Demultiplexer`` splits. With
    dropouts, a ``ZeroOrderHold`` ``last_reading`` keeps the last delivered reading
    (initially zero; a NaN reading is kept too: the sensor repeats what it sent).
    No noise (``noise_scale = 0`` or ``noise_std = 0``): no random source.
    With ``enabled = False`` the reading is the input, exactly; the status is then
    ``[0, 0, nonfinite]``.

    Between sample instants (a plant stepping faster than ``period``) the reading
    follows the true wrench with the noise, drift and faults of the last sample.
    """

    def __init__(self, config: SensorConfig | None = None, period: float = 1e-3):
        Diagram.__init__(self)
        self.config = p = config if config is not None else SensorConfig()
        validate_sensor_config(p, "SensorConfig")
        self.period = sample_period("period", period)
        builder = DiagramBuilder()
        readout = builder.AddNamedSystem("readout", FtReadout(p, self.period))
        self.readout = readout
        self.saturation_limit = readout.saturation_limit
        if readout.noise_input is not None:
            source = builder.AddNamedSystem("noise", RandomSource(RandomDistribution.kGaussian, 6, self.period))
            hold = builder.AddNamedSystem("noise_hold", ZeroOrderHold(self.period, 6))
            builder.Connect(source.get_output_port(), hold.get_input_port())
            builder.Connect(hold.get_output_port(), readout.noise_input)
        split = builder.AddNamedSystem("split", Demultiplexer([6, 3]))
        builder.Connect(readout.reading_and_status_output, split.get_input_port())
        if readout.last_reading_input is not None:
            last = builder.AddNamedSystem("last_reading", ZeroOrderHold(self.period, 6))
            builder.Connect(split.get_output_port(0), last.get_input_port())
            builder.Connect(last.get_output_port(), readout.last_reading_input)
        builder.ExportInput(readout.ft_wrench_true_input, "ft_wrench_true_S")
        builder.ExportOutput(split.get_output_port(0), "ft_wrench_S")
        builder.ExportOutput(split.get_output_port(1), "sensor_status")
        builder.BuildInto(self)
        self.ft_wrench_true_input = self.GetInputPort("ft_wrench_true_S")
        self.ft_wrench_output = self.GetOutputPort("ft_wrench_S")
        self.sensor_status_output = self.GetOutputPort("sensor_status")


class FtReadout(LeafSystem):
    """The Python part of :class:`FtSensorModel`: one reading and its status per
    evaluation, from the true wrench, the held noise sample and (with dropouts) the
    last delivered reading.

    Inputs: ``ft_wrench_true_S`` (6); ``noise`` (6, standard normal; declared only
    when the sensor is noisy, attribute ``noise_input``, else None);
    ``last_reading`` (6, the last delivered reading; declared only with dropouts,
    ``last_reading_input``, else None). Output ``reading_and_status`` (9):
    ``[ft_wrench_S (6); sensor_status (3)]`` as :class:`FtSensorModel` documents.
    Stateless: the noise and the last reading come in through the inputs.
    """

    def __init__(self, config: SensorConfig, period: float):
        super().__init__()
        p = config  # checked by FtSensorModel, which builds this block
        self._period = float(period)
        self._dropouts = _intervals(p, "dropouts", self._period) if p.enabled else []
        self._bursts = _intervals(p, "nonfinite_bursts", self._period) if p.enabled else []
        std = _six(p, "noise_std") * float(p.noise_scale)
        noisy = p.enabled and bool(np.any(std > 0))
        self._std_t = tuple(std.tolist())
        self._bias_t = tuple(_six(p, "bias").tolist())
        drift = _six(p, "drift_rate")
        self._drift_t = tuple(drift.tolist()) if np.any(drift != 0) else None
        res = _six(p, "resolution")
        rng_ = _six(p, "range")
        with np.errstate(invalid="ignore"):
            lim = np.where(res > 0, np.floor(rng_ / np.where(res > 0, res, 1.0) + 1e-9) * res, rng_)
        self.saturation_limit = lim  # the largest reading per axis
        self._hi_t = tuple(lim.tolist())
        self._res_t = tuple(res.tolist())
        self._finite_limits = tuple((i, float(lim[i])) for i in range(6) if math.isfinite(lim[i]))

        self.ft_wrench_true_input = self.DeclareVectorInputPort("ft_wrench_true_S", 6)
        self.noise_input = self.DeclareVectorInputPort("noise", 6) if noisy else None
        self.last_reading_input = self.DeclareVectorInputPort("last_reading", 6) if self._dropouts else None
        calc = self._calc if p.enabled else self._calc_passthrough
        self.reading_and_status_output = self.DeclareVectorOutputPort("reading_and_status", 9, plant_callback(calc))

    @staticmethod
    def _active(intervals, k):
        for a, b in intervals:
            if a <= k < b:
                return True
        return False

    def _calc_passthrough(self, context, output):
        u = self.ft_wrench_true_input.Eval(context).tolist()
        output.SetFromVector(u + [0.0, 0.0, 0.0 if all_finite(u) else 1.0])

    def _calc(self, context, output):
        # Python floats: for 6 numbers this is several times faster than numpy.
        t = context.get_time()
        k = sample_index(t, self._period)
        stale = 0.0
        if self._bursts and self._active(self._bursts, k):
            y = _NAN6
            stale = 1.0 if self._dropouts and self._active(self._dropouts, k) else 0.0
        elif self._dropouts and self._active(self._dropouts, k):
            y = self.last_reading_input.Eval(context).tolist()
            stale = 1.0
        else:
            u = self.ft_wrench_true_input.Eval(context).tolist()
            if self.noise_input is not None:
                row = [b + s * n for b, s, n in zip(self._bias_t, self._std_t,
                                                    self.noise_input.Eval(context).tolist())]
            else:
                row = self._bias_t
            if self._drift_t is not None:
                row = [ri + di * t for ri, di in zip(row, self._drift_t)]
            y = []
            for v, n, r, hi in zip(u, row, self._res_t, self._hi_t):
                v += n
                if r:
                    q = v / r
                    if q - q == 0.0:  # finite (no NaN, no inf)
                        v = round(q) * r
                if v > hi:
                    v = hi
                elif v < -hi:
                    v = -hi
                y.append(v)
        saturated = 0.0
        for i, hi in self._finite_limits:
            v = y[i]
            if v >= hi or v <= -hi:
                saturated = 1.0
                break
        output.SetFromVector(y + [stale, saturated, 0.0 if all_finite(y) else 1.0])


def reading_noise_std(config: SensorConfig) -> np.ndarray:
    """Standard deviation (6, ``[torque; force]`` in S) of the reading's error about
    the true wrench that the sensor's configuration implies, per sample: the
    Gaussian noise ``noise_scale noise_std`` and the quantisation's
    ``resolution / sqrt(12)`` (uniform, independent of the noise), in quadrature;
    zeros for an ideal sensor (``enabled`` false). Bias, drift and faults are not
    noise and are not counted."""
    if not config.enabled:
        return np.zeros(6)
    std = _six(config, "noise_std") * float(config.noise_scale)
    res = _six(config, "resolution")
    return np.sqrt(std ** 2 + res ** 2 / 12.0)


def noise_std_from_scatter(scatter_std_S, config: SensorConfig) -> np.ndarray:
    """Standard deviation (6, ``[torque; force]`` in S) of the reading's error per
    sample as a controller takes it from readings it recorded at rest: their measured
    scatter ``scatter_std_S`` (the standard deviation about each rest pose's mean),
    floored per axis at the quantisation's ``resolution / sqrt(12)`` (the datasheet's
    resolution, not the noise: below it a reading at rest stands still, and moves by
    it once the force does); zeros for an ideal sensor (``enabled`` false: its
    readings are the true wrench, their scatter round-off). The noise level the
    configuration sets is not read."""
    std = np.asarray(scatter_std_S, dtype=float).reshape(6)
    if not np.all(np.isfinite(std)) or np.any(std < 0):
        raise ValueError(f"scatter_std_S = {std.tolist()}: allowed: six finite numbers >= 0")
    if not config.enabled:
        return np.zeros(6)
    return np.maximum(std, _six(config, "resolution") / math.sqrt(12.0))


def lowpass_alpha(cutoff_hz: float, period: float) -> float:
    """Gain of the exact discretisation of a first-order low-pass with a held input:
    ``alpha = 1 - exp(-2 pi fc T)``; 1.0 (pass-through) for fc = 0 or inf."""
    if cutoff_hz == 0 or math.isinf(cutoff_hz):
        return 1.0
    return -math.expm1(-2.0 * math.pi * cutoff_hz * period)


class ForceLowPass(Diagram):
    """First-order discrete low-pass on a vector, Drake's discrete ``LinearSystem``
    (``time_period = period``): state ``x`` = the last output ``y_prev``,
    ``y = (1 - alpha) x + alpha u``, ``x_next = (1 - alpha) x + alpha u``, i.e.
    ``y_k = y_{k-1} + alpha (u_k - y_{k-1})`` with ``alpha = 1 - exp(-2 pi cutoff_hz
    period)``, the exact discretisation of ``tau dy/dt = u - y`` with a held input.

    Construction: ``ForceLowPass(cutoff_hz, period=1e-3, size=3, initial=None)``.
    Input ``f_in_W`` (size); output ``f_out_W`` (size), direct feedthrough
    (``y_prev`` initially ``initial`` or zeros; the state advances every ``period``
    from t = 0). For a unit step from zero the k-th sample's output (k = 1, 2, ...)
    is ``1 - (1 - alpha)^k``. ``cutoff_hz`` = 0 or inf: an exact pass-through
    (Drake's ``PassThrough``, no state).

    A LinearSystem has no hold: a non-finite input makes the state non-finite. In
    the controller the filter's input is the case selector's ``f_rcm_hat_W``,
    which is always finite (the selector outputs zero for a non-finite estimate).
    """

    def __init__(self, cutoff_hz: float, period: float = 1e-3, size: int = 3, initial=None):
        Diagram.__init__(self)
        if isinstance(cutoff_hz, bool) or not isinstance(cutoff_hz, (int, float)) or not (
            cutoff_hz >= 0
        ):
            raise ValueError(f"cutoff_hz must be a number >= 0 Hz (0 or inf: pass-through), got {cutoff_hz!r}")
        self.period = sample_period("period", period)
        integer("size", size, 1)
        self.size = n = int(size)
        self.cutoff_hz = float(cutoff_hz)
        self.alpha = a = lowpass_alpha(self.cutoff_hz, self.period)
        self.passthrough = cutoff_hz == 0 or math.isinf(cutoff_hz)
        y0 = np.zeros(n) if initial is None else np.asarray(initial, dtype=float).reshape(-1)
        if y0.shape != (n,) or not np.all(np.isfinite(y0)):
            raise ValueError(f"initial must be {n} finite numbers, got {initial!r}")
        self.initial = y0
        #: One cutoff in both cases (rcm_drake.control.force_filter.CaseLowPass has two).
        self.alpha_case2 = a
        builder = DiagramBuilder()
        if self.passthrough:
            system = builder.AddNamedSystem("pass_through", PassThrough(n))
        else:
            eye = np.eye(n)
            system = builder.AddNamedSystem("lowpass", LinearSystem(
                A=(1.0 - a) * eye, B=a * eye, C=(1.0 - a) * eye, D=a * eye, time_period=self.period))
            system.configure_default_state(y0)
        builder.ExportInput(system.get_input_port(), "f_in_W")
        builder.ExportOutput(system.get_output_port(), "f_out_W")
        builder.BuildInto(self)
        self.f_in_input = self.GetInputPort("f_in_W")
        self.f_out_output = self.GetOutputPort("f_out_W")
