# Regulation at 40 deg (section 4.3, Fig. 4.2, Table 4.1): the leg rests for 5 s, then the
# controller holds it 40 deg above its relaxed rest for 25 s. Transient RMS 5-10 s, steady-state
# RMS 10-30 s. Angles of trial protocols are the shank angle above the subject's relaxed rest
# (the theta of eq. 4.6 for an identified subject), extension positive.
name: regulation-40
description: Rest, then a 40 deg set point at t = 5 s for 25 s (Table 4.1).
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop:
      name: regulation
      duration_s: 30
      set_points: [[0, 0], [5, 40]]
      transient_s: [5, 10]
      ssrms_s: [10, 30]
