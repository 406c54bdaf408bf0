# Chapter 5's tracking (section 5.4, Fig. 5.4): a 10-50 deg sinusoid with a period of 4 s for
# 150 s, long enough that several motor phases (each T_r ln 5, 46 s for SCI2) complete.
# Steady-state RMS from 2 s to the end. Runnable with switching, dca and nmpc.
name: switching-sinusoid
description: 10-50 deg sinusoid, period 4 s, for 150 s (section 5.4).
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop:
      name: tracking
      duration_s: 150
      sinusoid: {low_deg: 10, high_deg: 50, period_s: 4}
      transient_s: [0, 2]
      ssrms_s: [2, 150]
