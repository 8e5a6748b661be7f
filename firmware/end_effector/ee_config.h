// End-effector firmware settings (thesis 2.2): 20-hole tray, Nema 17 at 1.8 deg/step,
// 12 V 59 W sealed linear solenoid.  Change them here; the host tests use the same names.
#pragma once
#include <stdint.h>

#ifndef EE_HOLES
#define EE_HOLES 20                 // holes in the sample tray (requirement c: 20 samples per run)
#endif
#ifndef EE_STEP_ANGLE_CENTIDEG
#define EE_STEP_ANGLE_CENTIDEG 180  // 1.80 deg per full step (Nema 17)
#endif
#ifndef EE_MICROSTEPS
#define EE_MICROSTEPS 1             // A4988 / DRV8825 MS1..MS3 pins (1 = full steps)
#endif
#define EE_PULSE_MS 60              // solenoid on-time per punch
#define EE_MAX_PULSE_MS 150         // hard limit on one coil pulse (59 W coil)
#define EE_DUTY_PCT 25              // duty-cycle guard: rest >= on * (100 - duty) / duty
#define EE_STEP_MS 5                // step period (200 steps/s)
#define EE_HAS_HOME 1               // home switch closed at hole 1's position
#define EE_HAS_INDEX 1              // slot switch closed at every hole position (stall detection)
#define EE_HAS_LID 1                // lid switch closed when the lid is shut

// Steps per hole are derived, never typed in: 360 deg / holes / step angle * microsteps.
#define EE_STEPS_PER_REV (36000L / EE_STEP_ANGLE_CENTIDEG * EE_MICROSTEPS)
#define EE_STEPS_PER_HOLE (EE_STEPS_PER_REV / EE_HOLES)
static_assert(36000L % EE_STEP_ANGLE_CENTIDEG == 0, "the step angle must divide 360 deg");
static_assert(EE_STEPS_PER_REV % EE_HOLES == 0, "the hole pitch must be a whole number of steps");
static_assert(EE_HOLES >= 1 && EE_HOLES <= 32, "the firmware keeps a 32-bit hole mask");
static_assert(EE_PULSE_MS > 0 && EE_PULSE_MS <= EE_MAX_PULSE_MS, "pulse must respect the coil's limit");
