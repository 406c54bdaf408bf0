# Bad protocol for tests/test_cli.py: an unknown step kind on line 6.
name: unknown_kind
steps:
  - threshold_ramp: {count: 4}

  - pendullum: {drops: 2}
