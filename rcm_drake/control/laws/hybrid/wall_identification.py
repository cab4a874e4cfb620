"""The abdominal wall's identification (plain numpy): the circular excitation of
the RCM, the Butterworth high-pass in second-order sections, recursive
instrumental-variable least squares with forgetting and the dynamic stiffness
``Z = K + i w B`` it estimates. The model: :mod:`.observer` (item 2) and docs/hybrid.md."""
import math

__all__ = ["excitation", "butterworth_highpass_sos", "sos_step", "iv_rls_step", "dynamic_stiffness"]


def excitation(t: float, amplitude: float, omega: float, E):
    """(x_exc, v_exc): the circular excitation ``a (cos(w t) e1 + sin(w t) e2)`` and its
    rate (3 each, world; E's slow rotation with the shaft neglected in the rate)."""
    c, s = math.cos(omega * t), math.sin(omega * t)
    return amplitude * (c * E[:, 0] + s * E[:, 1]), amplitude * omega * (-s * E[:, 0] + c * E[:, 1])


def butterworth_highpass_sos(cutoff_hz: float, T: float, order: int = 4):
    """Second-order sections ``[(b0, b1, b2, a1, a2), ...]`` of a digital Butterworth
    high-pass (bilinear transform with pre-warping), order even."""
    wc = 2.0 / T * math.tan(math.pi * cutoff_hz * T)  # pre-warped analog cutoff
    K = 2.0 / T
    sections = []
    for k in range(order // 2):
        # analog section s^2 / (s^2 + (wc / Q) s + wc^2), Q of the Butterworth poles
        Qk = 1.0 / (2.0 * math.cos(math.pi * (2 * k + 1) / (2 * order)))
        a0 = K * K + K * wc / Qk + wc * wc
        b0 = K * K / a0
        sections.append((b0, -2.0 * b0, b0, (2.0 * wc * wc - 2.0 * K * K) / a0,
                         (K * K - K * wc / Qk + wc * wc) / a0))
    return sections


def sos_step(sos, z, u):
    """One sample through cascaded biquads (transposed direct form II), vectorised over
    channels: ``z`` (sections x 2 x channels) is updated in place; returns the output."""
    x = u
    for i, (b0, b1, b2, a1, a2) in enumerate(sos):
        y = b0 * x + z[i, 0]
        z[i, 0] = b1 * x - a1 * y + z[i, 1]
        z[i, 1] = b2 * x - a2 * y
        x = y
    return x


def iv_rls_step(sums, c_f: complex, c_x: complex, zeta: complex, lam: float):
    """Recursive IV least squares with forgetting for ``c_f = -Z c_x`` with instrument
    ``zeta``: ``sums = [S_fz, S_xz, W2]`` updated (complex, complex, real)."""
    S_fz, S_xz, W2 = sums
    zc = zeta.conjugate()
    return [lam * S_fz + c_f * zc, lam * S_xz + c_x * zc, lam * lam * W2 + 1.0]


def dynamic_stiffness(S_fz: complex, S_xz: complex, omega: float):
    """``(K, B)`` from ``Z = -S_fz / S_xz = K + i w B``; None when S_xz is zero."""
    if S_xz == 0:
        return None
    Z = -S_fz / S_xz
    return Z.real, Z.imag / omega
