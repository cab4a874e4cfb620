# The case selector against contact force and sensor noise: the noisy main job
# (ATI Gamma sensor model, start-up tare, 20 Hz low-pass) with one scripted
# lateral tip contact from 3.2 to 6 s of an 8 s run (0.1 s ramps), of 0.5, 1 or
# 3 N (2 N: noise_monte_carlo.yaml), at 1 and 3 x the Gamma's noise, 20 noise seeds each: how often the
# selected case is wrong (truth: case 2 while the tip is loaded), how long the
# onset and the release take to be detected, and whether the case chatters.
title: Case selector, contact force x noise (20 seeds)
scenario: ../breathing_iiwa_noisy.yaml
set: {duration_s: 8}
grid:
  external_forces:
    - [{at: tip, force_W: [0.0, 0.5, 0.0], start_s: 3.2, end_s: 6.0, ramp_s: 0.1}]
    - [{at: tip, force_W: [0.0, 1.0, 0.0], start_s: 3.2, end_s: 6.0, ramp_s: 0.1}]
    - [{at: tip, force_W: [0.0, 3.0, 0.0], start_s: 3.2, end_s: 6.0, ramp_s: 0.1}]
  sensor.noise_scale: [1.0, 3.0]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
metrics: [wrong_case_fraction, selector.onset_delay_max_s, selector.release_delay_max_s,
          selector.interruptions, selector.false_onsets, rcm_error_mm.steady_max]
