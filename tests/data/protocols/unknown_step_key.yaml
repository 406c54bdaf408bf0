# Bad protocol for tests/test_cli.py: a misspelt key (trian_s) on line 8.
name: unknown_step_key
sample_rate_Hz: 100
steps:
  - threshold_ramp:
      knee_deg: 60
      count: 4
      trian_s: 1
