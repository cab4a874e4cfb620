# A retraction during breathing: the tip, beside an organ (a compliant
# hydroelastic block, 100 kPa, fixed in the world, its side face 2 mm from the
# tip sphere), pushes its side 4 mm aside in 0.5 s (about 1.2 N across the
# shaft), holds it for 2.4 s and lets go. The tip's force is Drake's contact; the
# controller sees only the F/T reading (a real sensor: breathing_iiwa_noisy).
base: breathing_iiwa_noisy.yaml
duration_s: 8.0
plant: {contact_model: hydroelastic_with_fallback, discrete_contact_approximation: lagged}
tissue:
  - {name: organ, relative_to: tip, position_m: [0.0, 0.037, 0.015], size_m: [0.06, 0.06, 0.03],
     hydroelastic_modulus_Pa: 100000.0, dissipation_s_m: 1.0, friction: 0.3}
tip_trajectory:
  kind: waypoints
  waypoints:
    - {at_s: 3.0, offset_m: [0.0, 0.0, 0.0]}
    - {at_s: 3.5, offset_m: [0.0, 0.006, 0.0]}
    - {at_s: 5.9, offset_m: [0.0, 0.006, 0.0]}
    - {at_s: 6.4, offset_m: [0.0, 0.0, 0.0]}
