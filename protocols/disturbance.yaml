# Regulation at 40 deg with impulse disturbances (Fig. 4.4, Table 4.3): two taps of about 10 N m
# on the arm at 15 s and 25 s. On the simulated rig a 10 N m torque pulse of 0.1 s pushes the shank
# (towards flexion, as a tap on the arm does); on a real rig the experimenter taps the arm.
name: disturbance
description: 40 deg regulation with ~10 N m taps at 15 s and 25 s (Table 4.3).
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
steps:
  - closed_loop:
      name: regulation
      duration_s: 30
      set_points: [[0, 0], [5, 40]]
      disturbances:
        - {at_s: 15, torque_Nm: -10, duration_s: 0.1}
        - {at_s: 25, torque_Nm: -10, duration_s: 0.1}
      transient_s: [5, 10]
      ssrms_s: [10, 30]
