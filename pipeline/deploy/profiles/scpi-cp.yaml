# A supply (or programmable source) with a native constant-power setting: the runner sends the power directly.
name: SCPI source with a constant-power mode
termination: {read: "\n", write: "\n"}
timeout_ms: 500
commands:
  identify: "*IDN?"
  output_on: "OUTP ON"
  output_off: "OUTP OFF"
  set_power: "SOUR:POW {watts:.4f}"
  measure_voltage: "MEAS:VOLT?"
  measure_current: "MEAS:CURR?"
limits:
  # power_w: 4.0               # the power bound of runner.py record when --max-power-w is not given
