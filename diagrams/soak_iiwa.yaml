# The soak (docs/soak.md, `rcm-drake soak`): breathing_iiwa over LCM with 1 period
# of latency and 5 % lost messages on the status, the command and the F/T
# channels (independent draws per channel). `rcm-drake soak` sets duration_s from
# --minutes and control_period_s to the driver's 5 ms status period.
base: breathing_iiwa.yaml
lcm:
  faults:
    status: {latency_periods: 1, drop_rate: 0.05, seed: 11}
    command: {latency_periods: 1, drop_rate: 0.05, seed: 12}
    ft: {latency_periods: 1, drop_rate: 0.05, seed: 13}
