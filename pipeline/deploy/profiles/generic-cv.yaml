# A SCPI bench supply without a constant-power mode (the common case): the runner holds constant power in
# software, setting V = sqrt(P·R) from the measured V and I every --period-s (see runner.py, VisaDriver).
# The commands are the SCPI-99 subset most single-channel supplies accept; check yours against its manual.
name: generic SCPI supply, constant-voltage mode with a software constant-power loop
termination: {read: "\n", write: "\n"}
timeout_ms: 500                 # per query; the watchdog (--watchdog-s) decides when silence means stop
commands:
  identify: "*IDN?"
  output_on: "OUTP ON"
  output_off: "OUTP OFF"
  set_voltage: "VOLT {volts:.4f}"
  set_current: "CURR {amps:.4f}"   # sent once: the current limit below
  set_power: null
  measure_voltage: "MEAS:VOLT?"
  measure_current: "MEAS:CURR?"
limits:
  voltage_v: 30.0               # never set above this
  current_a: 1.0                # the supply's current limit, and a cap on V = I_max·R
  # power_w: 4.0                # the power bound of runner.py record when --max-power-w is not given
software_cp:
  probe_voltage_v: 0.2          # the first resistance reading, before any real power
  min_current_a: 0.005          # below this, R from V/I is noise: the last good R is kept
