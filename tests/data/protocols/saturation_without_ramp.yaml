# Bad protocol for tests/test_cli.py: current_mA: saturation (line 8) with no earlier threshold_ramp.
name: saturation_without_ramp
steps:
  - push_pull: {knee_deg: [0, 20, 40, 60, 80]}
  - rest: {duration_s: 10}
  - isometric:
      knee_deg: [10, 40, 70]
      current_mA: saturation
