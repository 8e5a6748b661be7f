# Component catalogue for leafkit.sizing.choose_components.
# Entries marked source: thesis are the parts the thesis selected (section 2.2).  Entries marked
# source: illustrative are typical ratings of common parts of the same family, included so that the
# selection rule has something to reject; check a vendor datasheet before buying one.
solenoids:
  - name: sealed linear solenoid, 12 V, 59 W
    force_ozf: 191        # at 10 % stroke (thesis 2.2.1)
    stroke_fraction: 0.10
    voltage_V: 12
    power_W: 59
    mass_kg: 0.45
    source: thesis
  - name: open-frame push solenoid, 12 V, 20 W
    force_ozf: 80
    stroke_fraction: 0.10
    voltage_V: 12
    power_W: 20
    mass_kg: 0.12
    source: illustrative
  - name: tubular push solenoid, 12 V, 36 W
    force_ozf: 140
    stroke_fraction: 0.10
    voltage_V: 12
    power_W: 36
    mass_kg: 0.30
    source: illustrative
steppers:
  - name: Nema 17, 34 mm body
    holding_torque_Nm: 0.26
    step_angle_deg: 1.8
    mass_kg: 0.22
    source: illustrative
  - name: Nema 17, 40 mm body
    holding_torque_Nm: 0.40
    step_angle_deg: 1.8
    mass_kg: 0.28
    source: illustrative
  - name: Nema 17 stepper motor, 0.46 N m
    holding_torque_Nm: 0.46
    step_angle_deg: 1.8
    mass_kg: 0.30
    source: thesis
  - name: Nema 17, 48 mm body
    holding_torque_Nm: 0.55
    step_angle_deg: 1.8
    mass_kg: 0.36
    source: illustrative
