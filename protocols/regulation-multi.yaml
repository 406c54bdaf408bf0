# Multi-set-point regulation (Fig. 4.3, Table 4.2): 40 deg from 5 s, 20 deg from 15 s, 60 deg from
# 25 s to 35 s. Each set point's steady-state RMS is over its last 5 s (rms_ssrms_<i>_deg in the
# metrics: 10-15 s, 20-25 s, 30-35 s); the overall steady-state RMS is that of the last set point.
name: regulation-multi
description: Set points 40, 20 and 60 deg for 10 s each (Table 4.2).
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop:
      name: regulation
      duration_s: 35
      set_points: [[0, 0], [5, 40], [15, 20], [25, 60]]
