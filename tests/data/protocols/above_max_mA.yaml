# Bad protocol for tests/test_cli.py: a current above the protocol's max_mA on line 9.
name: above_max_mA
stimulation:
  max_mA: 60
steps:
  - threshold_ramp:
      count: 4
      first_mA: 20
      last_mA: 75
