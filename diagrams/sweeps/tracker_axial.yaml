# What tracker the axial target needs (issue 10): the hybrid law with an optical
# tracker fused along the shaft (compare_sine_tracked.yaml: sine 2 cm p-p at
# 0.25 Hz, 1 x ATI Gamma noise, 10 ms latency), over the tracker's per-frame noise
# and frame period. Target: steady peak |x_rcm - x_trocar| <= 0.3 mm, with the
# lateral targets (trocar to axis <= 0.05 mm, lateral port force <= 0.05 N) kept.
title: Tracker noise and frame rate against the RCM point's distance to the port
scenario: ../compare_sine_tracked.yaml
set: {duration_s: 16}
grid:
  law_settings.tracker.position_noise_m: [0.00005, 0.00012, 0.00025, 0.0005]
  law_settings.tracker.frame_period_s: [0.004, 0.017]
metrics: [comparison.rcm_point_offset_mm.steady_max, comparison.rcm_error_mm.steady_max,
          comparison.lateral_port_force_N.steady_max]
