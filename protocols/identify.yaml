# The identification protocol of the source, chapters 2 and 3 (all tests, in the source's order,
# fatigue last). Angles are anatomical knee angles in degrees (0 = full extension), times in s,
# currents in mA. `fesrun protocol check protocols/identify.yaml` prints its summary.
name: identify
description: >
  Threshold/saturation ramp (Test 1), push/pull holds (Test 2), isometric contractions at
  saturation (Test 3), pendulum drops (Test 4), sinusoidal stimulation (Test 5), then a rest and
  the potentiation/fatigue/recovery protocol of section 3.4.1.
sample_rate_Hz: 100
stimulation:
  channel: 1
  frequency_Hz: 35        # the source's 35 Hz, 400 us pulses (section 2.2.1)
  pulse_width_us: 400
  max_mA: 80              # participants found more uncomfortable (section 2.2.2)

steps:
  - threshold_ramp:       # Test 1: 20 amplitudes 20-80 mA, 2 s trains, 2 s rest
      knee_deg: 60
      first_mA: 20
      last_mA: 80
      count: 20
      train_s: 2
      rest_s: 2

  - push_pull:            # Test 2: the relaxed leg held at each angle
      knee_deg: [0, 2.5, 5, 10, 20, 30, 40, 50, 60, 70, 80, 85, 90, 95]
      settle_s: 1.5
      hold_s: 3

  - isometric:            # Test 3: contractions at saturation at 7 angles; activation step
      knee_deg: [10, 22, 35, 47, 60, 72, 85]
      current_mA: saturation
      train_s: 2
      rest_s: 20

  - pendulum:             # Test 4: dropped from near full extension
      release_knee_deg: 5
      drops: 3
      record_s: 10

  - sinusoid:             # Test 5: 8 s period aiming for a 10-70 deg range of motion
      period_s: 8
      periods: 5
      range_deg: [10, 70]

  - rest:                 # let the muscle recover before the fatigue protocol
      duration_s: 300

  - fatigue:              # section 3.4.1: 10 x 1 s potentiation, 3 min at saturation, recovery
      knee_deg: 60
      current_mA: saturation
      potentiation_trains: 10
      potentiation_train_s: 1
      potentiation_rest_s: 10
      fatigue_s: 180
      recovery_trains: 30
      recovery_train_s: 1
      recovery_every_s: 10
