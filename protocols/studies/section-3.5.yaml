# Section 3.5's study (Tables 3.2-3.5): the fatigue-compensating controller (FC) against PD, five
# 30 s tracking trials (0-45 deg, period 2 s) per leg with each controller, both legs of each
# participant; RMS and steady-state RMS errors (and the RMS current) averaged per leg and compared
# by the Wilcoxon signed-rank test on the per-leg means (six pairs for three participants).
# The source states neither the order of the trials nor the rest between them: a randomised order
# and 2 minutes of rest are this file's choices.
# Holm over the three metrics is this file's choice too, and with six pairs it can never reach
# 0.05: the smallest exact two-sided p of six pairs is 1/32 = 0.031, times 3 is 0.094. The source
# tested each table on its own; `correction: none` reproduces that.
study: section-3.5
description: FC vs PD, 0-45 deg tracking, 5 trials per leg and controller (Tables 3.2-3.5).
protocol: tracking-30s
conditions:
  fc: {controller: fc}
  pd: {controller: pd}
legs: [RL, LL]
repetitions: 5
order: randomised
seed: 35
rest_between_s: 120
metrics: [ssrms_deg, rms_deg, rms_current_mA]
comparisons: [[fc, pd]]
test: wilcoxon
alpha: 0.05
correction: holm
