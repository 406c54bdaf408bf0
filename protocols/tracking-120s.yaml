# Two-minute sinusoidal tracking (section 3.5, Fig. 3.6-3.7, Tables 3.4-3.5): the same trajectory
# for 120 s, where fatigue shows; the final fatigue estimate is Table 3.5's figure.
name: tracking-120s
description: 0-45 deg sinusoid, period 2 s, 120 s (Tables 3.4-3.5).
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop:
      name: tracking
      duration_s: 120
      sinusoid: {low_deg: 0, high_deg: 45, period_s: 2}
