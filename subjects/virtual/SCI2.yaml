# Virtual participant SCI2: the source's participant with a T10 spinal cord injury (female,
# 1.61 m, 52 kg) as chapter 5 simulates her (Table 5.1): the same person as SCI1, with the
# exponential torque-length and tanh torque-velocity curves of section 5.1 fitted to Table 6.1's,
# no activation dynamics (section 5.1: the stimulation acts at once) and the fatigue of eq. 5.7.
# alpha = 1/J with J = 0.275 kg m^2; beta = m g l_c / J with m = 6.09 kg, l_c = 0.357 m,
# g = 9.80665 m/s^2 (77.5 1/s^2; Table 6.1's 64.1 for SCI1 differs, ERRATA "Chapter 5").
# theta_eq: Table 5.1 omits it; Table 6.1's 0.561 rad is the same participant (ERRATA).
# psi_v(0) = c4 (1 + tanh(1/c4)) = 1.136, as printed (ERRATA "Chapter 5").
# Recruitment is NOT in the source: threshold 30 mA and saturation 70 mA are assumptions (as SCI1's).
# The motor: K_m = 6 N m/A (Table 5.1); the current and torque limits are assumptions.
id: SCI2
description: Participant with a T10 spinal cord injury (virtual), chapter 5 of the source (Table 5.1).
source: Table 5.1; theta_eq from Table 6.1; recruitment and motor limits assumed
knee:
  alpha: 3.636364
  beta: 77.53066
  theta_eq: 0.561
  phi0: 0.5
  d1: 17.0
  d2: 0.6
  d3: 0.005
  d4: 5.048
  d5: 98.57
  d6: -28.56
muscle:
  model: exp_tanh
  c1: 248.7
  c2: 1.382
  c3: 0.820
  c4: 0.587
  c5: 1.105
stimulation:
  threshold_mA: 30.0
  saturation_mA: 70.0
  frequency_Hz: 35
  pulse_width_us: 400
  max_mA: 80
fatigue:
  T_f: 2.9
  T_r: 28.5
  mu_min: 0.1
motor:
  torque_constant_Nm_per_A: 6.0
  max_current_A: 8.0
  max_torque_Nm: 40.0
