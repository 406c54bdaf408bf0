# Section 4.3's fatigue comparison (Fig. 4.5): the NMPC (chapter 4's formulation, as the protocol
# sets it) against PID, one 60 s regulation at 40 deg with 15 lb on the arm between two isometric
# contractions per leg with each controller; the normalised torque-time integral of the second
# contraction (ntti_s: lower means more fatigue) and the regulation's steady-state RMS error.
# The source ran the two on separate days, rested: a day's rest here (on the simulator, a day of
# recovery for the muscle).
study: section-4.3
description: NMPC vs PID fatigue comparison, one trial per leg and controller on separate days (Fig. 4.5).
protocol: fatigue-comparison
conditions:
  nmpc: {controller: nmpc}
  pid: {controller: pid}
legs: [RL, LL]
repetitions: 1
order: counterbalanced
rest_between_s: 86400
metrics: [ntti_s, ssrms_deg]
test: auto
alpha: 0.05
correction: holm
