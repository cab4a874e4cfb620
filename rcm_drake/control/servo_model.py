"""The robot's joint position servo as the controller models it, and its
identification from data a lab can record.

Model, per joint i (the servo law the ``servo`` acceleration method assumes,
:mod:`rcm_drake.control.inputs`): ``a = kp_i (q_d - q) + kd_i (v_d - v)``,
stepped at the servo's own time step h with ``v' = v + h a``, ``q' = q + h v'``;
the reference ``[q_d; v_d] = [p_m; (p_m - p_{m-1}) / T]`` is the command p_m sent
at the controller's sample m (period T = N h), in force from one servo step after
that sample plus ``delay_periods`` whole periods. At the samples t_k, with
``x_k = [q(t_k) - q0; v(t_k)]`` and ``u_m`` the reference of command m (zero
before the first),

    x_{k+1} = F^N x_k + F^(N-1) G u_{k-1-d} + S_(N-1) u_{k-d},
    F = [[1 - h^2 kp, h - h^2 kd], [-h kp, 1 - h kd]],  G = [[h^2 kp, h^2 kd], [h kp, h kd]],
    S_m = sum_{j<m} F^j G.

A :class:`ServoModel` holds the fitted numbers (per-joint kp, kd; one delay in
control periods; the control period and servo step it was identified at; the
fit's residual) and is what ``controller_inputs.servo_model: FILE`` names: a YAML
file written by ``rcm-drake identify`` and read with Drake's ``yaml_load_typed``.

Data (:func:`excitation`): around the start pose, with the instrument out of
the port, each joint's command steps between levels of ``amplitude_rad`` (0.5 to 1
times it, alternating sides, random holds), each step a raised-cosine ramp of
``ramp_s`` (a smooth ramp: a stiff computed-torque servo asked for a sharp step
of a few mrad needs more torque than the arm's joints give). The measured joint
positions (quantised, as the driver reports them) are recorded at every sample
against the commands sent.

Fit (:func:`fit_servo`, numpy only): the model above from rest, per joint; the
delay over a grid of whole periods (an LTI response delayed by d samples is the
undelayed one shifted by d: one simulation serves every d); for each d,
(log kp, log kd) by Levenberg-Marquardt on the position residual, from the best
point of a coarse grid over (omega_n, zeta); the delay is the one of the least
residual summed over the joints (each joint's residual relative to its
motion).
"""
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_data

from rcm_drake.core.checks import ScenarioError, bad, integer, positive, vec, whole_multiple
from rcm_drake.core.typed import load_typed, one_line

__all__ = ["ServoModel", "validate_servo_model", "load_servo_model", "save_servo_model",
           "ServoExcitationConfig", "validate_servo_excitation_config", "excitation",
           "servo_response", "fit_servo", "ServoFit", "MAX_DELAY_PERIODS"]

#: The longest delay a model may have (control periods).
MAX_DELAY_PERIODS = 100


@dataclass
class ServoModel:
    """A joint position servo's model (see the module docstring): per joint
    ``kp`` (1/s^2) and ``kd`` (1/s); the command's delay ``delay_periods`` (whole
    periods of ``control_period_s``, s, the period it was identified at); the
    servo's own step ``servo_time_step_s`` (s); ``residual_rms_rad`` (per joint,
    the fit's RMS position residual; empty when not fitted) and a free ``note``
    (where it comes from)."""

    kp: list[float] = field(default_factory=list)
    kd: list[float] = field(default_factory=list)
    delay_periods: int = 0
    control_period_s: float = 0.001
    servo_time_step_s: float = 0.001
    residual_rms_rad: list[float] = field(default_factory=list)
    note: str = ""

    @property
    def delay_s(self) -> float:
        return self.delay_periods * self.control_period_s


def validate_servo_model(m: ServoModel, where: str = "servo_model") -> None:
    """One ScenarioError naming ``where.<field>``."""
    n = len(m.kp)
    if n < 1:
        bad(f"{where}.kp", m.kp, "a list of positive numbers, one per joint")
    vec(f"{where}.kp", m.kp, n, lo=0.0, strict=True)
    vec(f"{where}.kd", m.kd, n, lo=0.0, strict=True, what=f"(one per joint, as kp: {n})")
    integer(f"{where}.delay_periods", m.delay_periods, 0, MAX_DELAY_PERIODS)
    positive(f"{where}.control_period_s", m.control_period_s)
    positive(f"{where}.servo_time_step_s", m.servo_time_step_s)
    whole_multiple(f"{where}.control_period_s", m.control_period_s, m.servo_time_step_s,
                   "servo_time_step_s")
    if len(m.residual_rms_rad):
        vec(f"{where}.residual_rms_rad", m.residual_rms_rad, n, lo=0.0, what="(or empty)")


def load_servo_model(path, where: str = "controller_inputs.servo_model") -> ServoModel:
    """A :class:`ServoModel` from a YAML file (Drake's ``yaml_load_typed`` over the
    schema's defaults); one ScenarioError naming ``where`` for a missing,
    malformed or out-of-range file."""
    allowed = ("identified | nominal | a servo model YAML file written by `rcm-drake identify` "
               "(relative to the scenario file)")
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(f"{where} = {str(path)!r}: file not found; allowed: {allowed}")
    try:
        data = yaml_load_data(p.read_text(encoding="utf-8"))
    except Exception as e:  # noqa: BLE001 - report the YAML problem as ours
        raise ScenarioError(f"{where} = {str(path)!r}: not valid YAML ({one_line(e)}); "
                            f"allowed: {allowed}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{where} = {str(path)!r}: expected a mapping; allowed: {allowed}")
    model = load_typed(ServoModel, data, f"{where} ({p.name})")
    validate_servo_model(model, f"{where} ({p.name})")
    return model


def save_servo_model(model: ServoModel, path) -> Path:
    """Write ``model`` as YAML (Drake's ``yaml_dump_typed``); returns the path."""
    p = Path(path)
    p.write_text(yaml_dump_typed(model), encoding="utf-8")
    return p


@dataclass
class ServoExcitationConfig:
    """The servo identification's excitation (see the module docstring):
    levels of ``amplitude_rad`` (rad) around the start pose, raised-cosine ramps
    of ``ramp_s`` between them, holds drawn in [``hold_min_s``, ``hold_max_s``],
    ``duration_s`` in all; delays up to ``max_delay_s`` are tried; ``seed`` draws
    the levels and holds."""

    amplitude_rad: float = 1.0e-3
    ramp_s: float = 0.03
    hold_min_s: float = 0.04
    hold_max_s: float = 0.15
    duration_s: float = 1.5
    max_delay_s: float = 0.02
    seed: int = 0


def validate_servo_excitation_config(c: ServoExcitationConfig, where: str = "servo_excitation") -> None:
    if not (isinstance(c.amplitude_rad, (int, float)) and 0 < c.amplitude_rad <= 0.02):
        bad(f"{where}.amplitude_rad", c.amplitude_rad, "a number in (0, 0.02] rad")
    positive(f"{where}.ramp_s", c.ramp_s)
    positive(f"{where}.hold_min_s", c.hold_min_s)
    if not (isinstance(c.hold_max_s, (int, float)) and math.isfinite(c.hold_max_s)
            and c.hold_max_s >= c.hold_min_s):
        bad(f"{where}.hold_max_s", c.hold_max_s, f"a number >= hold_min_s ({c.hold_min_s})")
    positive(f"{where}.duration_s", c.duration_s)
    if not (isinstance(c.max_delay_s, (int, float)) and 0 <= c.max_delay_s <= 0.1):
        bad(f"{where}.max_delay_s", c.max_delay_s, "a number in [0, 0.1] s")
    integer(f"{where}.seed", c.seed)


def excitation(config: ServoExcitationConfig, n: int, period: float) -> np.ndarray:
    """The commands (K x n, rad, offsets from the start pose) sent at the samples
    k = 0 .. K-1 (period ``period``, K = duration / period): per joint, levels of
    0.5 to 1 ``amplitude_rad`` on alternating sides, held for a random time,
    joined by raised-cosine ramps of ``ramp_s``; the first hold at zero."""
    rng = np.random.default_rng(int(config.seed))
    K = max(int(round(config.duration_s / period)), 2)
    t = np.arange(K) * period
    p = np.zeros((K, n))
    A, tau = config.amplitude_rad, config.ramp_s
    for i in range(n):
        level, start, side = 0.0, rng.uniform(config.hold_min_s, config.hold_max_s) / 2, rng.choice((-1.0, 1.0))
        while start < t[-1]:
            target = side * A * rng.uniform(0.5, 1.0)
            s = np.clip((t - start) / tau, 0.0, 1.0)
            mask = t >= start
            p[mask, i] = level + (target - level) * 0.5 * (1.0 - np.cos(math.pi * s[mask]))
            level, side = target, -side
            start += tau + rng.uniform(config.hold_min_s, config.hold_max_s)
    return p


def _period_matrices(kp, kd, h: float, N: int):
    """Per column (C,): F^N, F^(N-1) G and S_(N-1) (each C x 2 x 2) of the module's model."""
    kp, kd = np.asarray(kp, float), np.asarray(kd, float)
    C = kp.shape[0]
    F = np.empty((C, 2, 2))
    F[:, 0, 0], F[:, 0, 1] = 1.0 - h * h * kp, h - h * h * kd
    F[:, 1, 0], F[:, 1, 1] = -h * kp, 1.0 - h * kd
    G = np.empty((C, 2, 2))
    G[:, 0, 0], G[:, 0, 1] = h * h * kp, h * h * kd
    G[:, 1, 0], G[:, 1, 1] = h * kp, h * kd
    P = np.broadcast_to(np.eye(2), (C, 2, 2)).copy()  # F^j
    S = np.zeros((C, 2, 2))
    for _ in range(N - 1):
        S += P @ G
        P = F @ P
    # now P = F^(N-1), S = S_(N-1)
    return F @ P, P @ G, S


def servo_response(kp, kd, h: float, N: int, p, delay: int = 0) -> np.ndarray:
    """The model's positions ``q(t_k) - q0`` (K x C) at the samples, from rest,
    for the commands ``p`` (K x C, offsets from q0) sent at the samples, per
    column its ``kp``, ``kd`` (C,), servo step ``h``, period ``N h`` and a delay of
    ``delay`` periods. Non-finite where the model is unstable."""
    p = np.asarray(p, float)
    K, C = p.shape
    T = N * h
    AN, B1, B2 = _period_matrices(np.broadcast_to(kp, (C,)), np.broadcast_to(kd, (C,)), h, N)
    u = np.zeros((K + 1, C, 2))  # u[m + 1] = reference of command m; u[0] = 0 (before the first)
    u[1:, :, 0] = p
    u[1:, :, 1] = np.diff(np.vstack([np.zeros((1, C)), p]), axis=0) / T
    q = np.empty((K, C))
    with np.errstate(over="ignore", invalid="ignore"):
        # step k: x_{k+1} = F^N x_k + f_k, f_k = F^(N-1) G u_{k-1} + S_(N-1) u_k (u_{-1} = 0)
        up, uc = u[:-1], u[1:]
        f0 = B1[:, 0, 0] * up[:, :, 0] + B1[:, 0, 1] * up[:, :, 1] + B2[:, 0, 0] * uc[:, :, 0] + B2[:, 0, 1] * uc[:, :, 1]
        f1 = B1[:, 1, 0] * up[:, :, 0] + B1[:, 1, 1] * up[:, :, 1] + B2[:, 1, 0] * uc[:, :, 0] + B2[:, 1, 1] * uc[:, :, 1]
        a00, a01, a10, a11 = AN[:, 0, 0], AN[:, 0, 1], AN[:, 1, 0], AN[:, 1, 1]
        x0, x1 = np.zeros(C), np.zeros(C)
        for k in range(K):
            q[k] = x0
            x0, x1 = a00 * x0 + a01 * x1 + f0[k], a10 * x0 + a11 * x1 + f1[k]
    if delay:
        q = np.vstack([np.zeros((delay, C)), q[:-delay]])
    return q


def _shifted(q, d: int):
    """``q`` (K x ...) delayed by d samples (zeros first)."""
    if d == 0:
        return q
    return np.concatenate([np.zeros((d,) + q.shape[1:]), q[:-d]], axis=0)


@dataclass
class ServoFit:
    """The fit's result: the model, and per joint and tried delay the fitted
    kp, kd and RMS residual (``per_delay``: (D+1) x n arrays), each joint's
    best delay (``best_delay_per_joint``)."""

    model: ServoModel
    kp_per_delay: np.ndarray
    kd_per_delay: np.ndarray
    residual_per_delay: np.ndarray
    best_delay_per_joint: list


#: The coarse grid the fit starts from: omega_n (rad/s) and zeta.
_OMEGA_GRID = np.geomspace(20.0, 2000.0, 28)
_ZETA_GRID = np.array([0.3, 0.5, 0.7, 1.0, 1.4, 2.0, 3.0])
#: How many of the grid's best delays the fit refines.
LM_DELAYS = 3


def fit_servo(p, q, h: float, N: int, max_delay: int, iterations: int = 30) -> ServoFit:
    """Fit the module's model to commands ``p`` and measured positions ``q``
    (both K x n, offsets from q0, at the samples of period ``N h``): per joint
    kp, kd for each delay 0 .. ``max_delay`` periods, then one delay for all
    joints (module docstring)."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    K, n = p.shape
    if q.shape != (K, n) or K < 10:
        raise ValueError(f"need commands and positions of the same shape (>= 10 samples), got {p.shape}, {q.shape}")
    D = int(max_delay)
    # Coarse grid, every delay from one simulation per grid point (shifts).
    w, z = np.meshgrid(_OMEGA_GRID, _ZETA_GRID, indexing="ij")
    kp_g, kd_g = (w ** 2).ravel(), (2.0 * z * w).ravel()
    stable = np.array([np.all(np.abs(np.linalg.eigvals(
        np.array([[1 - h * h * a, h - h * h * b], [-h * a, 1 - h * b]]))) < 1.0)
        for a, b in zip(kp_g, kd_g)])
    kp_g, kd_g = kp_g[stable], kd_g[stable]
    G = len(kp_g)
    cols_p = np.repeat(p, G, axis=1)  # column j * G + g
    base = servo_response(np.tile(kp_g, n), np.tile(kd_g, n), h, N, cols_p).reshape(K, n, G)
    scale = np.maximum(np.sqrt(np.mean(q ** 2, axis=0)), 1e-12)  # each joint's motion
    kp0 = np.empty((D + 1, n))
    kd0 = np.empty((D + 1, n))
    grid_total = np.empty(D + 1)
    for d in range(D + 1):
        with np.errstate(over="ignore", invalid="ignore"):
            sse = np.sum((_shifted(base, d) - q[:, :, None]) ** 2, axis=0)  # n x G
        sse = np.where(np.isfinite(sse), sse, np.inf)
        best = np.argmin(sse, axis=1)
        kp0[d], kd0[d] = kp_g[best], kd_g[best]
        grid_total[d] = np.sum(sse[np.arange(n), best] / (K * scale ** 2))
    # Levenberg-Marquardt on (log kp, log kd), all (delay, joint) pairs at once, for
    # the delays the grid puts first (the others keep their grid point).
    tried = np.sort(np.argsort(grid_total)[:LM_DELAYS])
    theta = np.stack([np.log(kp0[tried]), np.log(kd0[tried])], axis=-1).reshape(-1, 2)
    delays = np.repeat(tried, n)
    joints = np.tile(np.arange(n), len(tried))
    P_cols = p[:, joints]
    Q_cols = q[:, joints]
    lam = np.full(len(theta), 1e-3)
    eps = 1e-6

    def residuals(th):
        """(K x M) residuals of the parameter sets ``th`` (M x 2: one per column of
        P_cols, or several such sets stacked), the delay of each column's."""
        reps = len(th) // len(delays)
        r = servo_response(np.exp(th[:, 0]), np.exp(th[:, 1]), h, N, np.tile(P_cols, reps))
        out = np.empty_like(r)
        cols_d, Q = np.tile(delays, reps), np.tile(Q_cols, reps)
        for d in tried:
            cols = cols_d == d
            out[:, cols] = _shifted(r[:, cols], d) - Q[:, cols]
        return out

    r = residuals(theta)
    cost = np.sum(r ** 2, axis=0)
    for _ in range(iterations):
        M_ = len(theta)
        both = residuals(np.vstack([theta + [eps, 0.0], theta + [0.0, eps]]))  # one run for both
        J = np.stack([(both[:, :M_] - r) / eps, (both[:, M_:] - r) / eps], axis=-1)
        JtJ = np.einsum("kma,kmb->mab", J, J)
        Jtr = np.einsum("kma,km->ma", J, r)
        pending = np.ones(len(theta), dtype=bool)  # columns still looking for a better point
        step = np.zeros_like(theta)
        for _ in range(10):
            Ad = JtJ + lam[:, None, None] * (np.eye(2) * np.diagonal(JtJ, axis1=1, axis2=2)[:, :, None] + 1e-30)
            step = np.clip(-np.linalg.solve(Ad, Jtr[:, :, None])[:, :, 0], -1.0, 1.0)
            step[~pending] = 0.0
            trial = theta + step
            r_t = residuals(trial)
            with np.errstate(over="ignore", invalid="ignore"):
                cost_t = np.sum(r_t ** 2, axis=0)
            cost_t = np.where(np.isfinite(cost_t), cost_t, np.inf)
            better = pending & (cost_t < cost)
            theta[better], r[:, better], cost[better] = trial[better], r_t[:, better], cost_t[better]
            lam = np.where(better, lam / 3.0, np.where(pending, lam * 4.0, lam))
            pending &= ~better
            if not np.any(pending):
                break
        if np.max(np.abs(step)) < 1e-9:
            break
    kp, kd = kp0.copy(), kd0.copy()
    kp[tried] = np.exp(theta[:, 0]).reshape(len(tried), n)
    kd[tried] = np.exp(theta[:, 1]).reshape(len(tried), n)
    with np.errstate(over="ignore", invalid="ignore"):
        r_all = servo_response(kp.ravel(), kd.ravel(), h, N, np.tile(p, D + 1))
    rms = np.empty((D + 1, n))
    for d in range(D + 1):
        r = _shifted(r_all[:, d * n:(d + 1) * n], d) - q
        with np.errstate(over="ignore", invalid="ignore"):
            rms[d] = np.sqrt(np.mean(r ** 2, axis=0))
    rms = np.where(np.isfinite(rms), rms, np.inf)
    total = np.sum((rms / scale) ** 2, axis=1)
    d_best = int(np.argmin(total))
    model = ServoModel(kp=kp[d_best].tolist(), kd=kd[d_best].tolist(), delay_periods=d_best,
                       control_period_s=N * h, servo_time_step_s=h,
                       residual_rms_rad=rms[d_best].tolist())
    return ServoFit(model=model, kp_per_delay=kp, kd_per_delay=kd, residual_per_delay=rms,
                    best_delay_per_joint=np.argmin(rms, axis=0).tolist())
