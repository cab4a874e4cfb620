# A slide along tissue during breathing: the tip goes down onto an organ 1 mm
# below it (a compliant hydroelastic block, 100 kPa, fixed in the world), presses
# 3 mm into it (about 0.7 N), slides 20 mm across it along +y in 2 s (Coulomb
# friction 0.3: about 0.2 N against the motion, across the shaft) and lifts off
# at the far end. The tip's force is Drake's contact; the controller sees only the
# F/T reading (a real sensor: breathing_iiwa_noisy).
base: breathing_iiwa_noisy.yaml
duration_s: 8.0
plant: {contact_model: hydroelastic_with_fallback, discrete_contact_approximation: lagged}
tissue:
  - {name: organ, relative_to: tip, position_m: [0.0, 0.0, -0.001], size_m: [0.06, 0.06, 0.03],
     hydroelastic_modulus_Pa: 100000.0, dissipation_s_m: 1.0, friction: 0.3}
tip_trajectory:
  kind: waypoints
  waypoints:
    - {at_s: 3.0, offset_m: [0.0, 0.0, 0.0]}
    - {at_s: 3.4, offset_m: [0.0, 0.0, -0.004]}
    - {at_s: 3.6, offset_m: [0.0, 0.0, -0.004]}
    - {at_s: 5.6, offset_m: [0.0, 0.02, -0.004]}
    - {at_s: 5.8, offset_m: [0.0, 0.02, -0.004]}
    - {at_s: 6.2, offset_m: [0.0, 0.02, 0.0]}
