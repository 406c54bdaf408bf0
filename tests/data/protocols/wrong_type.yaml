# Bad protocol for tests/test_cli.py: a string where a number goes, line 5.
name: wrong_type
steps:
  - pendulum:
      record_s: ten
