# Noise Monte Carlo: the noisy main job (ATI Gamma sensor model, start-up
# tare, 20 Hz low-pass, 20 ms dwell on the paper's criterion) with a 2 N tip contact from 3.2
# to 6 s, at 0, 1 and 3 x the Gamma's noise, 20 noise seeds each: the steady
# RCM error and how often the case selector picks the wrong case (truth: case
# 2 while the tip is loaded, else 1), with their spread over the seeds.
title: Noise Monte Carlo (breathing with a tip contact, 20 seeds)
scenario: ../breathing_iiwa_noisy.yaml
set:
  duration_s: 8
  external_forces: [{at: tip, force_W: [0.0, 2.0, 0.0], start_s: 3.2, end_s: 6.0, ramp_s: 0.1}]
grid:
  sensor.noise_scale: [0.0, 1.0, 3.0]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
metrics: [rcm_error_mm.steady_max, wrong_case_fraction, wrong_case_informative_fraction,
          port_force_N.steady_max, selector.onset_delay_max_s, selector.release_delay_max_s]
