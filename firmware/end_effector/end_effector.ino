// leafkit end effector: 12 V 59 W sealed linear solenoid punch + Nema 17 tray indexer (thesis 2.2).
//
// The protocol parser and the state machine are in ee_core.cpp (plain C++, tested on the host
// with the same vectors as the Python simulator); this sketch only wires them to the pins.
//
// Wiring (Arduino Uno / Nano, 5 V logic):
//   D9  -> gate of a logic-level N-MOSFET (e.g. IRLZ44N) through 100 ohm, 10 k gate pull-down;
//          the MOSFET switches the solenoid's low side; a flyback diode (e.g. 1N5822) across the coil;
//          12 V supply sized for ~5 A (59 W / 12 V) pulses, with a bulk capacitor near the coil.
//   D3  -> STEP, D4 -> DIR, D5 -> EN (active low) of an A4988 or DRV8825; set its current limit
//          for the Nema 17; MS pins as EE_MICROSTEPS in ee_config.h.
//   D6  <- home switch (closed = LOW, at hole 1), D7 <- index slot switch (closed = LOW at every
//          hole), D8 <- lid switch (closed = LOW when the lid is shut).  All INPUT_PULLUP.
//   USB serial at 115200 baud, lines end in '\n'.
//
//   Until setup() runs (reset, then about 1 s of bootloader after the USB port opens) every pin floats:
//   the 10 k gate pull-down keeps the coil off; fit a 10 k pull-up from EN to 5 V (driver off, no
//   holding current) and a 10 k pull-down on STEP (no stray steps).  On an A4988 carrier tie
//   SLEEP to RESET.
//
// Safety beyond the core: a coil that stays on longer than EE_MAX_PULSE_MS is switched off by
// the delay loop below; the watchdog resets a hung board (2 s, and 250 ms while the coil is on);
// the coil pin is driven LOW first thing in setup().  The watchdog needs a bootloader that turns
// it off after a watchdog reset (Optiboot: Uno, and Nano with the "ATmega328P" bootloader, not
// "Old Bootloader", which keeps resetting).
#include <Arduino.h>
#include <EEPROM.h>
#include <avr/wdt.h>
#include <stddef.h>

#include "ee_config.h"
#include "ee_core.h"

static const uint8_t PIN_COIL = 9, PIN_STEP = 3, PIN_DIR = 4, PIN_EN = 5;
static const uint8_t PIN_HOME = 6, PIN_INDEX = 7, PIN_LID = 8;

// Two EEPROM slots, each with a generation counter and a CRC: a reset in the middle of a write
// leaves the other slot intact, and load() takes the newest valid one.
struct Record {
  uint32_t gen;
  ee::Nv nv;
  uint16_t crc;
};
static_assert(2 * sizeof(Record) <= E2END + 1, "two state records must fit in the EEPROM");

static uint16_t record_crc(const Record& r) {
  return ee::crc16(reinterpret_cast<const uint8_t*>(&r), offsetof(Record, crc));
}

// A switch's level is the majority of three reads 0.1 ms apart: a spike on a switch wire (the coil
// and the motor switch amperes next to them) is outvoted either way, and a contact that bounces
// is read again at the next step (5 ms later).
static bool closed(uint8_t pin) {
  uint8_t low = 0;
  for (uint8_t i = 0; i < 3; ++i) {
    if (i) delayMicroseconds(100);
    if (digitalRead(pin) == LOW) ++low;
  }
  return low >= 2;
}

class ArduinoHw : public ee::Hw {
 public:
  uint32_t gen = 0;
  uint8_t slot = 0;
  uint32_t coil_since = 0;
  bool coil_on = false;

  uint32_t now_ms() override { return millis(); }
  void delay_ms(uint32_t ms) override {
    uint32_t start = millis();
    while (millis() - start < ms) {
      wdt_reset();
      if (coil_on && millis() - coil_since > EE_MAX_PULSE_MS) coil(false);  // hard pulse limit
    }
  }
  void coil(bool on) override {
    if (on && !coil_on) {
      // while the coil is on, a hang resets the board within 250 ms instead of 2 s: at reset the pin
      // floats and the 10 k gate pull-down switches the MOSFET off
      wdt_enable(WDTO_250MS);
      coil_since = millis();
    }
    digitalWrite(PIN_COIL, on ? HIGH : LOW);
    if (!on && coil_on) wdt_enable(WDTO_2S);  // the EEPROM writes that follow may take ~0.9 s
    coil_on = on;
  }
  void enable(bool on) override { digitalWrite(PIN_EN, on ? LOW : HIGH); }
  void step() override {
    digitalWrite(PIN_STEP, HIGH);
    delayMicroseconds(4);  // A4988 >= 1 us, DRV8825 >= 1.9 us
    digitalWrite(PIN_STEP, LOW);
  }
  bool home_switch() override { return closed(PIN_HOME); }
  bool index_switch() override { return closed(PIN_INDEX); }
  bool lid_closed() override { return closed(PIN_LID); }
  bool load(ee::Nv& nv) override {
    Record a, b;
    EEPROM.get(0, a);
    EEPROM.get(sizeof(Record), b);
    bool va = record_crc(a) == a.crc, vb = record_crc(b) == b.crc;
    if (!va && !vb) return false;
    const Record& r = (va && (!vb || a.gen >= b.gen)) ? a : b;
    slot = (&r == &a) ? 0 : 1;
    gen = r.gen;
    nv = r.nv;
    return true;
  }
  void save(const ee::Nv& nv) override {
    Record r;
    r.gen = ++gen;
    r.nv = nv;
    r.crc = record_crc(r);
    slot ^= 1;  // write the older slot
    EEPROM.put(slot * sizeof(Record), r);  // put() only rewrites bytes that changed
  }
  void send(const char* line) override { Serial.print(line); }
};

static ArduinoHw hw;
static ee::Core* core = nullptr;

void setup() {
  digitalWrite(PIN_COIL, LOW);
  pinMode(PIN_COIL, OUTPUT);
  digitalWrite(PIN_EN, HIGH);
  pinMode(PIN_EN, OUTPUT);
  pinMode(PIN_STEP, OUTPUT);
  pinMode(PIN_DIR, OUTPUT);
  digitalWrite(PIN_DIR, LOW);  // the tray only turns one way
  pinMode(PIN_HOME, INPUT_PULLUP);
  pinMode(PIN_INDEX, INPUT_PULLUP);
  pinMode(PIN_LID, INPUT_PULLUP);
  Serial.begin(115200);
  wdt_enable(WDTO_2S);
  static ee::Core c(hw, ee::default_config());
  core = &c;
  core->boot();
}

void loop() {
  wdt_reset();
  while (Serial.available() > 0) core->receive((uint8_t)Serial.read());
}
