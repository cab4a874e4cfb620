# The case selector on a tissue contact: diagrams/tissue_retraction_iiwa.yaml (the
# tip's force from Drake's hydroelastic contact) at 1 and 3 x the ATI Gamma's
# noise, 20 noise seeds each: wrong-case fraction (truth: case 2 while the tip
# touches at all; and with contacts below 0.1 N counted either way), onset and
# release delays (from the first touch and from 0.1 N), chatter.
title: Case selector, tissue retraction (20 seeds)
scenario: ../tissue_retraction_iiwa.yaml
grid:
  sensor.noise_scale: [1.0, 3.0]
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
metrics: [wrong_case_fraction, selector.wrong_case_resolved_fraction, selector.onset_delay_max_s,
          selector.release_delay_max_s, selector.onset_delay_resolved_max_s,
          selector.release_delay_resolved_max_s, selector.interruptions, rcm_error_mm.steady_max]
