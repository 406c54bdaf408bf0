# Sinusoidal tracking (section 3.5, Fig. 3.5, Tables 3.2-3.3): from 0 to 45 deg above rest with a
# period of 2 s for 30 s. Steady-state RMS ignores the first two periods (4-30 s).
name: tracking-30s
description: 0-45 deg sinusoid, period 2 s, 30 s (Table 3.2).
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop:
      name: tracking
      duration_s: 30
      sinusoid: {low_deg: 0, high_deg: 45, period_s: 2}
