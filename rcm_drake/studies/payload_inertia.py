"""Does the payload's rotational inertia matter? (issue 18). ``payload.source:
identified`` identifies the payload's mass, centre of mass and the sensor's bias from
static poses, which cannot see its rotational inertia (a wrist excitation identifies it,
rcm_drake.sensing.inertia_identification). This study bounds what an inertia off by a
factor costs: one closed-loop run (the scenario as given, e.g. a
breathing run of the hybrid law on measured inputs), then the run's own estimator
evaluated again on every logged sample (the F/T reading, the measured joint state and
the accelerations the controller used, eta) with the rotational inertia about the
centre of mass scaled by each factor (0.5, 1.5: off by 50 %), against the same
estimator with the inertia it ran with. The difference is the inertia's effect alone
(the reading's noise is the same on both sides).

Reported, per factor, over the steady window: the largest and the RMS change of the
lateral RCM force estimate (case 1 and case 2, ``|P df|``, N) and of gamma_hat; for
scale, the hybrid law's steady peak lateral port force in the same run. Command::

    PYTHONPATH=$PWD .venv/bin/python -m rcm_drake.studies.payload_inertia diagrams/compare_sine.yaml
"""
from __future__ import annotations

import json
import sys

import numpy as np

from rcm_drake.analysis import metrics as M
from rcm_drake.control.estimator import RcmForceEstimator
from rcm_drake.outputs.run_folder import run_scenario
from rcm_drake.scenario import load_scenario

__all__ = ["inertia_effect", "FACTORS", "main"]

FACTORS = (0.5, 1.5)


def _inputs(signals, accelerations: str):
    """The estimator's inputs per logged sample: the reading, joint state and eta as
    the controller had them; the accelerations the controller ``used`` (measured
    inputs: derived; ideal: the true ones) or the plant's ``true`` ones."""
    ft = signals["ft_measured_S"] if "ft_measured_S" in signals else signals["ft_wrench_S"]
    state = (signals["robot_state_measured"] if "robot_state_measured" in signals
             else np.hstack([signals["q"], signals["v"]]))
    accel = (signals["robot_acceleration_used"]
             if accelerations == "used" and "robot_acceleration_used" in signals
             else signals["robot_acceleration"])
    return ft, state, accel, signals["eta"]


def _evaluate(estimator, ft, state, accel, eta, rows):
    context = estimator.CreateDefaultContext()
    ports = [estimator.GetInputPort(name) for name in ("ft_wrench_S", "robot_state",
                                                        "robot_acceleration", "eta")]
    out = {name: [] for name in ("f_rcm_case1_W", "f_rcm_case2_W", "gamma_hat", "d_ins_W",
                                 "lateral_force")}
    for k in rows:
        for port, value in zip(ports, (ft[k], state[k], accel[k], [eta[k]])):
            port.FixValue(context, np.asarray(value, float))
        for name in out:
            out[name].append(estimator.GetOutputPort(name).Eval(context).copy())
    return {name: np.array(v) for name, v in out.items()}


def inertia_effect(scenario, factors=FACTORS, stride: int = 1) -> dict:
    """Run ``scenario`` and bound the effect of its payload's rotational inertia on the
    RCM force estimate (module docstring); every ``stride``-th steady sample, with the
    accelerations the controller used and with the plant's true ones."""
    r = run_scenario(scenario, figures=False, replay=False)
    sig = r.signals
    ran = r.loop.blocks["estimator"]
    station = r.loop.station
    steady = np.flatnonzero(M.steady_mask(sig["t"]))[::stride]
    common = dict(config=scenario.estimator, period=scenario.control_period_s, tare=ran.tare,
                  payload_mass_kg=ran.payload_mass, payload_com_S=ran.p_SScm)
    plant, robot = station.control_plant, station.control_handles.robot

    def estimator(factor):
        return RcmForceEstimator(plant, robot, payload_inertia_cm_S=factor * ran.payload_inertia_cm_S,
                                 **common)

    result = dict(inertia_cm_S=ran.payload_inertia_cm_S.tolist(), samples=int(steady.size),
                  inputs=r.metrics["inputs"]["mode"],
                  lateral_port_force_N_steady_max=M.comparison_metrics(sig)["lateral_port_force_N"]["steady_max"],
                  min_lateral_force_N=scenario.estimator.min_lateral_force_N, accelerations={})
    for accelerations in ("used", "true"):
        inputs = _inputs(sig, accelerations)
        nominal = _evaluate(estimator(1.0), *inputs, steady)
        n = nominal["d_ins_W"] / np.linalg.norm(nominal["d_ins_W"], axis=1, keepdims=True)
        # gamma_hat is informative (the selector reads it) above min_lateral_force_N
        informative = nominal["lateral_force"].ravel() >= scenario.estimator.min_lateral_force_N
        per_factor = {}
        for factor in factors:
            scaled = _evaluate(estimator(factor), *inputs, steady)
            entry = {}
            for case in ("f_rcm_case1_W", "f_rcm_case2_W"):
                d = np.linalg.norm(M.lateral(scaled[case] - nominal[case], n), axis=1)
                entry[case] = dict(max_N=float(np.max(d)), rms_N=float(np.sqrt(np.mean(d ** 2))))
            g = np.abs(scaled["gamma_hat"] - nominal["gamma_hat"]).ravel()[informative]
            entry["gamma_hat_informative"] = dict(
                samples=int(g.size), max=float(np.max(g)) if g.size else None,
                rms=float(np.sqrt(np.mean(g ** 2))) if g.size else None)
            per_factor[f"{factor:g}"] = entry
        result["accelerations"][accelerations] = per_factor
    return result


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path, overrides = argv[0], argv[1:]
    result = inertia_effect(load_scenario(path, overrides))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
