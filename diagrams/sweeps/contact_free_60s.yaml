# No contact for 60 s at 3 x the ATI Gamma's noise (the noisy main job: breathing
# 2 cm p-p at 0.25 Hz, start-up tare, 20 Hz low-pass), 5 noise seeds: the
# selected case must never change (the sequential test's false alarms: one per
# 10 h on average by design).
title: Contact-free, 60 s at 3 x Gamma noise
scenario: ../breathing_iiwa_noisy.yaml
set: {duration_s: 60, sensor.noise_scale: 3.0}
seeds: [0, 1, 2, 3, 4]
metrics: [selector.case_changes, selector.false_onsets, wrong_case_fraction, rcm_error_mm.steady_max]
