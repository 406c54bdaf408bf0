# Chapter 6's regulation (section 6.3, Figs. 6.2-6.3): the leg rests for 2 s, then the controller
# holds it 40 deg above rest for the remaining 58 s. Steady-state RMS 5-60 s, as section 6.3.
# Runnable with dca (FES and motor together), nmpc (FES only: the comparison of section 6.3, with
# the same weights) and switching. Angles: the shank angle above the subject's relaxed rest.
name: dca-regulation
description: Rest, then 40 deg from t = 2 s for 60 s in all (section 6.3).
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
controller:
  # section 6.3: "NMPC of FES ... using the same model and control parameters" (R = 20, FES only)
  nmpc: {formulation: fatigue, q_theta: 200, q_theta_dot: 20, q_activation: 20, q_fitness: 50, r: 20}
steps:
  - closed_loop:
      name: regulation
      duration_s: 60
      set_points: [[0, 0], [2, 40]]
      transient_s: [2, 5]
      ssrms_s: [5, 60]
