"""Physiological trocar motions: breathing, breathing with a cardiac ripple, and a
recorded trajectory from a CSV file (the ``trocar_motion`` kinds ``breathing``,
``breathing_heartbeat``, ``recorded``), as closed-form numpy functions, plus their
config checks.

Breathing (Lujan et al., Med Phys 1999, the radiotherapy motion model
``z(t) = z0 - A cos^(2n)(pi t / T - phi)``), written as a displacement from the
start position at end-exhale (phi = pi/2, so the motion starts at rest at d = 0)::

    d(tau) = A sin^(2n)(pi f tau),   tau = t - start_s,  f = 1 / T

along ``direction_W``: 0 at end-exhale, A at end-inhale (so ``amplitude_m`` is the
peak-to-peak excursion here, unlike ``sine``). For n >= 2 the trocar rests longer
near end-exhale than near end-inhale, the asymmetry of real breathing. Its rate is
``A 2n sin^(2n-1)(pi f tau) cos(pi f tau) pi f``. 0.2 Hz (12 breaths/min) is the
ventilation rate under pneumoperitoneum (Diagnostics 2024;14:2375); the compare
scenarios set it.

breathing_heartbeat adds a cardiac ripple ``h sin(2 pi f_c tau)`` along the same
direction. literature.md has no per-trocar figure for it: ``h = 0.5 mm`` and
``f_c = 1.2 Hz`` (72 beats/min) are assumptions.

recorded: a CSV file with the header line ``t,x,y,z`` and rows of seconds and
metres, the displacement from the start position (so the first row is ``0,0,0,0``),
linearly interpolated and held after its last row. Its path, when relative, is
relative to the scenario file (``load_scenario`` resolves it).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rcm_drake.core.checks import ScenarioError, bad, in_range, integer, positive
from rcm_drake.plant.robots import resolve_relative_robot_file

__all__ = ["breathing_displacement", "heartbeat_displacement", "read_recorded_csv",
           "resolve_relative_files", "validate_trocar_kinds", "MAX_DISPLACEMENT_M"]

#: The trocar joints' range (m): no displacement may exceed it.
MAX_DISPLACEMENT_M = 0.1


def breathing_displacement(A: float, f: float, n: int, tau: float) -> tuple[float, float]:
    """(d, d_dot): ``A sin^(2n)(pi f tau)`` and its rate (m, m/s); 0 for tau <= 0."""
    if tau <= 0.0:
        return 0.0, 0.0
    s, c = math.sin(math.pi * f * tau), math.cos(math.pi * f * tau)
    return A * s ** (2 * n), A * 2 * n * s ** (2 * n - 1) * c * math.pi * f


def heartbeat_displacement(h: float, f_c: float, tau: float) -> tuple[float, float]:
    """(d, d_dot): the cardiac ripple ``h sin(2 pi f_c tau)`` and its rate; 0 for tau <= 0."""
    if tau <= 0.0:
        return 0.0, 0.0
    w = 2 * math.pi * f_c
    return h * math.sin(w * tau), h * w * math.cos(w * tau)


def read_recorded_csv(path, where: str = "trocar_motion.file") -> tuple[np.ndarray, np.ndarray]:
    """(t (N), d (N x 3)) from a ``t,x,y,z`` CSV file; raises one ScenarioError naming
    ``where`` for a missing, unreadable or malformed file."""
    p = Path(path)
    allowed = ("a CSV file with the header line t,x,y,z and at least two rows of finite "
               "numbers (s, m relative to the start position), t strictly increasing from 0")
    if not str(path):
        bad(where, str(path), allowed)
    if not p.is_file():
        raise ScenarioError(f"{where} = {str(path)!r}: file not found; allowed: {allowed}")
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{where} = {str(path)!r}: cannot be read ({e}); "
                            f"allowed: {allowed}") from None
    rows = [line for line in lines if line.strip()]
    header = [h.strip().lower() for h in rows[0].split(",")] if rows else []
    if header != ["t", "x", "y", "z"]:
        raise ScenarioError(f"{where} = {str(path)!r}: header is {rows[0] if rows else ''!r}, "
                            f"expected 't,x,y,z'; allowed: {allowed}")
    data = []
    for i, line in enumerate(rows[1:], start=2):
        try:
            values = [float(v) for v in line.split(",")]
        except ValueError:
            values = []
        if len(values) != 4 or not all(map(math.isfinite, values)):
            raise ScenarioError(f"{where} = {str(path)!r}: line {i} ({line!r}) is not four finite "
                                f"numbers; allowed: {allowed}")
        data.append(values)
    if len(data) < 2:
        raise ScenarioError(f"{where} = {str(path)!r}: {len(data)} data row(s); allowed: {allowed}")
    a = np.array(data)
    t, d = a[:, 0], a[:, 1:]
    if t[0] != 0.0 or np.any(np.diff(t) <= 0):
        raise ScenarioError(f"{where} = {str(path)!r}: t must start at 0 and increase strictly; "
                            f"allowed: {allowed}")
    if np.any(np.abs(d[0]) > 1e-9):
        raise ScenarioError(f"{where} = {str(path)!r}: the first row is the start position, "
                            f"its x, y, z must be 0 (got {d[0].tolist()}); allowed: {allowed}")
    peak = float(np.max(np.linalg.norm(d, axis=1)))
    if peak > MAX_DISPLACEMENT_M:
        raise ScenarioError(f"{where} = {str(path)!r}: displacement up to {peak:.3g} m; allowed: "
                            f"at most {MAX_DISPLACEMENT_M} m (the trocar joints' range)")
    return t, d


def resolve_relative_files(layer: dict, folder) -> None:
    """In one layer of a scenario (a file's mapping, or an override's), make a relative
    ``trocar_motion.file`` and ``robot.file`` absolute against ``folder`` (the folder
    of the file that sets it; the current folder for YAML text and --set), so that
    the resolved scenario (a run folder's scenario.yaml) runs from anywhere."""
    resolve_relative_robot_file(layer, folder)
    motion = layer.get("trocar_motion")
    if isinstance(motion, dict) and isinstance(motion.get("file"), str) and motion["file"]:
        if not Path(motion["file"]).is_absolute():
            motion["file"] = str((Path(folder) / motion["file"]).resolve())


def validate_trocar_kinds(m, where: str) -> None:
    """Checks of the fields of the kinds breathing, breathing_heartbeat, recorded (each
    field is checked whatever the kind: an out-of-range value is an error even where
    the kind does not read it)."""
    integer(f"{where}.breathing_n", m.breathing_n, 1, 5, "(Lujan et al.: 1..3)")
    in_range(f"{where}.heartbeat_amplitude_m", m.heartbeat_amplitude_m, 0.0, 0.01, "m")
    positive(f"{where}.heartbeat_hz", m.heartbeat_hz)
    if m.kind in ("breathing", "breathing_heartbeat") and (
            m.amplitude_m + (m.heartbeat_amplitude_m if m.kind == "breathing_heartbeat" else 0.0)
            > MAX_DISPLACEMENT_M):
        bad(f"{where}.amplitude_m", m.amplitude_m,
            f"amplitude_m (+ heartbeat_amplitude_m) at most {MAX_DISPLACEMENT_M} m")
    if m.kind == "recorded":
        read_recorded_csv(m.file, f"{where}.file")
