# Fatigue comparison (section 4.3, Fig. 4.5): a 2 s isometric contraction at saturation, a 60 s
# regulation at 40 deg with a 15 lb (6.80 kg) weight on the arm that the controller's model is told
# about, then a 30 s isometric contraction. The second contraction's torque, normalised by the
# first one's peak, integrated over time is the normalised torque-time integral (ntti_s; lower
# means more fatigue). Run it once per controller on a rested participant (separate days).
#
# The NMPC runs as section 4.3 ran it: chapter 4's formulation, which knows nothing of fatigue and
# so lets the error grow as the muscle tires instead of raising the current. With fesrun's default
# NMPC (fitness in the prediction + offset-free correction, `--set formulation=fatigue --set
# offset_free=true`) the NMPC holds the angle as tightly as PID does and fatigues the muscle as much.
name: fatigue-comparison
description: 2 s contraction, 60 s regulation at 40 deg with 15 lb added, 30 s contraction (Fig. 4.5).
sample_rate_Hz: 100
stimulation: {channel: 1, frequency_Hz: 35, pulse_width_us: 400, max_mA: 80}
controller:
  nmpc: {formulation: chapter4, offset_free: false}
steps:
  - contraction: {name: before, knee_deg: 60, current_mA: saturation, settle_s: 2, duration_s: 2}
  - closed_loop:
      name: regulation
      duration_s: 65
      set_points: [[0, 0], [5, 40]]
      added_mass_kg: 6.80
      model_knows_mass: true
      transient_s: [5, 10]
      ssrms_s: [10, 65]
  - contraction: {name: after, knee_deg: 60, current_mA: saturation, settle_s: 2, duration_s: 30,
                  normalize_by: before}
