# A short identification for the demo and for quick checks: every test of protocols/identify.yaml,
# with fewer angles, drops and periods and a shorter fatigue protocol (about 8 min on a rig).
name: demo
description: Short variant of the built-in identification protocol.
sample_rate_Hz: 100
stimulation:
  channel: 1
  frequency_Hz: 35
  pulse_width_us: 400
  max_mA: 80

steps:
  - threshold_ramp: {knee_deg: 60, first_mA: 20, last_mA: 80, count: 20, train_s: 2, rest_s: 2}
  - push_pull: {knee_deg: [0, 2.5, 5, 10, 25, 40, 55, 70, 80, 90, 95], settle_s: 1.5, hold_s: 2}
  - isometric: {knee_deg: [10, 35, 60, 85], current_mA: saturation, train_s: 2, rest_s: 10}
  - pendulum: {release_knee_deg: 5, drops: 2, record_s: 8}
  - sinusoid: {period_s: 8, periods: 3, range_deg: [10, 70]}
  - fatigue:
      knee_deg: 60
      current_mA: saturation
      potentiation_trains: 5
      fatigue_s: 90
      recovery_trains: 12
