# pyvisa-sim definitions of the two kinds of supply the runner's profiles describe (tests only).
spec: "1.1"
devices:
  cp_supply:
    eom:
      ASRL INSTR: {q: "\n", r: "\n"}
      TCPIP INSTR: {q: "\n", r: "\n"}
    error: ERROR
    dialogues:
      - q: "*IDN?"
        r: "SIM,CP-SUPPLY,0,1.0"
      - q: "MEAS:VOLT?"
        r: "12.0000"
      - q: "MEAS:CURR?"
        r: "0.1500"
    properties:
      power:
        default: 0.0
        setter: {q: "SOUR:POW {:.4f}"}
        getter: {q: "SOUR:POW?", r: "{:.4f}"}
        specs: {min: 0, max: 10, type: float}
      output:
        default: "OFF"
        setter: {q: "OUTP {:s}"}
        getter: {q: "OUTP?", r: "{:s}"}
        specs: {valid: ["ON", "OFF"], type: str}
  cv_supply:
    eom:
      ASRL INSTR: {q: "\n", r: "\n"}
      TCPIP INSTR: {q: "\n", r: "\n"}
    error: ERROR
    dialogues:
      - q: "*IDN?"
        r: "SIM,CV-SUPPLY,0,1.0"
      - q: "MEAS:VOLT?"
        r: "4.0000"
      - q: "MEAS:CURR?"
        r: "0.2000"
    properties:
      voltage:
        default: 0.0
        setter: {q: "VOLT {:.4f}"}
        getter: {q: "VOLT?", r: "{:.4f}"}
        specs: {min: 0, max: 30, type: float}
      current:
        default: 0.0
        setter: {q: "CURR {:.4f}"}
        getter: {q: "CURR?", r: "{:.4f}"}
        specs: {min: 0, max: 3, type: float}
      output:
        default: "OFF"
        setter: {q: "OUTP {:s}"}
        getter: {q: "OUTP?", r: "{:s}"}
        specs: {valid: ["ON", "OFF"], type: str}
resources:
  ASRL1::INSTR: {device: cp_supply}
  ASRL2::INSTR: {device: cv_supply}
  TCPIP::10.0.0.2::INSTR: {device: cp_supply}
