"""The axial Cramer-Rao bound of the comparison's runs as a table
(docs/axial_observability.md): ``python -m rcm_drake.studies.axial_bound``.
The bound itself is :func:`rcm_drake.analysis.axial_information.axial_crlb`."""
from __future__ import annotations

import numpy as np

from rcm_drake.analysis.axial_information import axial_crlb
from rcm_drake.analysis.metrics import steady_mask
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import DIAGRAMS_DIR, load_scenario

#: The table of docs/axial_observability.md: (controller, noise_scale).
TABLE_ROWS = (("adaptive", 1.0), ("adaptive", 3.0), ("hybrid", 1.0), ("hybrid", 3.0))


def table(scenario_file: str = "compare_sine.yaml", rows=TABLE_ROWS, duration_s: float = 16.0,
          target_std_m: float = 1e-4) -> list[dict]:
    """Run each (controller, noise_scale) of ``rows`` on ``diagrams/<scenario_file>``
    for ``duration_s`` (logged every control period) and return one dict per row:
    the :func:`axial_crlb` figures over the second half, plus the run's own steady
    peak |x_rcm - x_trocar| for reference."""

    out = []
    for controller, noise_scale in rows:
        s = load_scenario(DIAGRAMS_DIR / scenario_file, [
            f"controller={controller}", f"sensor.noise_scale={noise_scale}",
            f"duration_s={duration_s}", "output.replay=false", "output.log_period_s=0.001"])
        sig = run_scenario(s, figures=False, replay=False).signals
        r = axial_crlb(sig, s.sensor, s.control_period_s, 0.5, target_std_m,
                       frequency_hz=s.trocar_motion.frequency_hz)
        win = steady_mask(sig["t"], 0.5)
        r.update(controller=controller, noise_scale=noise_scale, seal_damping=s.environment.seal_damping,
                 rcm_axial_err_peak_m=float(np.max(np.linalg.norm(
                     sig["x_rcm_W"][win] - sig["x_trocar_W"][win], axis=1))))
        r.pop("info_per_row")
        out.append(r)
    return out


def format_table(rows: list[dict]) -> str:
    """A Markdown table of :func:`table`'s rows."""
    b = rows[0]["target_std_m"] * 1e3 if rows else 0.1
    lines = ["| controller | noise (x Gamma) | rms lateral port force (N) | CRLB std, constant "
             "axial position (mm) | CRLB peak std, sinusoid at the trocar's frequency (mm) | "
             f"rms lateral force for {b:g} mm, constant (N) | the same, sinusoid (N) | "
             "sensor samples | the run's steady peak abs(x_rcm - x_trocar) (mm) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['controller']} | {r['noise_scale']:g} | {r['f_lat_rms_N']:.4f} | "
            f"{r['crlb_std_m'] * 1e3:.3f} | {r['crlb_std_breathing_m'] * 1e3:.3f} | "
            f"{r['f_lat_needed_N']:.3f} | {r['f_lat_needed_breathing_N']:.3f} | "
            f"{r['n_samples']} | {r['rcm_axial_err_peak_m'] * 1e3:.2f} |")
    return "\n".join(lines)


def format_scaled(rows: list[dict], peak_N: float = 0.05) -> str:
    """A Markdown table: each run's bounds with its lateral-force history scaled to a
    steady peak of ``peak_N`` (the bound is inversely proportional to the force)."""
    lines = [f"| controller | noise (x Gamma) | steady peak lateral force (N) | CRLB std at "
             f"{peak_N:g} N peak, constant (mm) | the same, sinusoid (mm) |",
             "|---|---|---|---|---|"]
    for r in rows:
        k = r["f_lat_peak_N"] / peak_N
        lines.append(f"| {r['controller']} | {r['noise_scale']:g} | {r['f_lat_peak_N']:.4f} | "
                     f"{r['crlb_std_m'] * k * 1e3:.3f} | {r['crlb_std_breathing_m'] * k * 1e3:.3f} |")
    return "\n".join(lines)


def main() -> None:
    """Print the tables of docs/axial_observability.md (four 16 s runs)."""
    rows = table()
    print(format_table(rows))
    print()
    print(format_scaled(rows))


if __name__ == "__main__":
    main()
