# Comparison set (issue 10), the axial target: compare_sine (2 cm p-p at 0.25 Hz
# across the shaft, 1 x ATI Gamma noise) with an optical tracker on the trocar
# fused by the hybrid law's observer along the shaft, the one direction the F/T
# sensor cannot see (docs/axial_observability.md). The tracker is assumed, of the
# class of current optical trackers: 0.12 mm per-frame noise (white, per axis),
# a frame every 4 ms (250 Hz), 10 ms latency. Both are the hybrid law's settings.
base: compare_sine.yaml
law_settings:
  observer: {tracker_fusion: axial}
  tracker: {latency_s: 0.01, frame_period_s: 0.004, position_noise_m: 0.00012, seed: 1}
