# A leg-extension rig with a RehaStim2 stimulator and fesrun's sensor board (docs/board-protocol.md).
# Check it with `fesrun rig check rigs/rehastim2.yaml` (it never stimulates); use it with --rig.
kind: serial
stimulator:
  driver: rehastim2
  port: /dev/ttyUSB0            # the RehaStim2's FTDI port (460800 baud, 8E1; set its latency timer to 1 ms)
  channel: 1                    # the quadriceps electrodes
sensors:
  driver: board
  port: /dev/ttyACM0
  encoder_counts_per_rev: 4096  # a 1024-line quadrature encoder
  encoder_zero_counts: 0        # the count at full extension
  load_cell: {N_per_unit: 0.01, offset: 0, moment_arm_m: 0.30}
  stale_ms: 50                  # no sample for this long stops the run
ceiling_mA: 100                 # the rig's own ceiling, whatever a participant's limit
slew_mA_per_s: 2000
knee_limits_deg: [-5, 120]      # outside them the run stops
prompt_timeout_s: 300           # the experimenter's longest answer to a request (stimulation is off meanwhile)
lock_tolerance_deg: 3           # a locked or held knee must read within this of the angle asked
