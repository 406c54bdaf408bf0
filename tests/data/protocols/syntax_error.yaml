# Bad protocol for tests/test_cli.py: a YAML syntax error on line 7.
name: syntax_error
steps:
  - threshold_ramp:
      count: 4
      train_s: 1
      rest_s: 1: 2
