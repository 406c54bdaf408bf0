# A quick identification: a short ramp and five passive holds (about 17 s).
name: tiny
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - threshold_ramp: {knee_deg: 60, first_mA: 20, last_mA: 80, count: 4, train_s: 1, rest_s: 1,
                     average_last_s: 0.5, lead_s: 3}
  - push_pull: {knee_deg: [0, 20, 40, 60, 80], settle_s: 0.5, hold_s: 0.5}
