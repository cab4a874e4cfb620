# Palpation during breathing: the tip goes down 5 mm onto an organ 1 mm below it
# (a compliant hydroelastic block, 100 kPa, moving with the patient, i.e. with
# the trocar), presses 4 mm into it (about 1.2 N), holds for 2.5 s while the
# breathing slides the organ under the held tip (friction 0.3), and comes back.
# The tip's force is Drake's contact; the controller sees only the F/T reading
# (a real sensor: breathing_iiwa_noisy). The selector's sequential test on the
# case-2 tip-force estimate finds the contact and its end (docs/selector.md).
base: breathing_iiwa_noisy.yaml
duration_s: 8.0
plant: {contact_model: hydroelastic_with_fallback, discrete_contact_approximation: lagged}
tissue:
  - {name: organ, relative_to: tip, position_m: [0.0, 0.0, -0.001], size_m: [0.06, 0.06, 0.03],
     hydroelastic_modulus_Pa: 100000.0, dissipation_s_m: 1.0, friction: 0.3, moves_with_patient: true}
tip_trajectory:
  kind: waypoints
  waypoints:
    - {at_s: 3.0, offset_m: [0.0, 0.0, 0.0]}
    - {at_s: 3.4, offset_m: [0.0, 0.0, -0.005]}
    - {at_s: 5.9, offset_m: [0.0, 0.0, -0.005]}
    - {at_s: 6.3, offset_m: [0.0, 0.0, 0.0]}
