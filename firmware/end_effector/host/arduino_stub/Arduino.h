// Minimal Arduino API for compiling and running end_effector.ino on the host (tests only).
// A tiny tray model turns STEP pulses into the home (D6) and index (D7) switch levels.
#pragma once
#include <stddef.h>
#include <stdint.h>
#include <string>

#define HIGH 1
#define LOW 0
#define OUTPUT 1
#define INPUT_PULLUP 2

namespace stub {
extern uint32_t clock_ms;
extern int pins[32];
extern long steps;
extern bool lid_open;
extern std::string rx, tx;
extern int wdt_timeout;           // WDTO_* set last (-1: watchdog off)
extern long coil_unguarded;       // coil switched on while the watchdog timeout was above 250 ms
extern uint32_t coil_on_at, coil_max_ms;
extern int glitch_pin, glitch_reads;  // the next glitch_reads reads of glitch_pin read the other level
}  // namespace stub

inline uint32_t millis() { return stub::clock_ms++; }  // time moves on each look at the clock
inline void delayMicroseconds(unsigned) {}
inline void pinMode(uint8_t, uint8_t) {}
inline void digitalWrite(uint8_t pin, uint8_t v) {
  if (pin == 3 && v == HIGH && stub::pins[3] == LOW && stub::pins[5] == LOW) ++stub::steps;  // STEP edge, EN low
  if (pin == 9 && v == HIGH && stub::pins[9] == LOW) {  // the coil goes on
    if (stub::wdt_timeout < 0 || stub::wdt_timeout > 4) ++stub::coil_unguarded;  // 4: WDTO_250MS
    stub::coil_on_at = stub::clock_ms;
  }
  if (pin == 9 && v == LOW && stub::pins[9] == HIGH && stub::clock_ms - stub::coil_on_at > stub::coil_max_ms)
    stub::coil_max_ms = stub::clock_ms - stub::coil_on_at;
  stub::pins[pin] = v;
}
inline int digitalRead(uint8_t pin) {
  int v = HIGH;
  if (pin == 6) v = stub::steps % 200 == 0 ? LOW : HIGH;  // home switch at hole 1
  if (pin == 7) v = stub::steps % 10 == 0 ? LOW : HIGH;   // index slot at every hole
  if (pin == 8) v = stub::lid_open ? HIGH : LOW;
  if (pin == stub::glitch_pin && stub::glitch_reads > 0) {
    --stub::glitch_reads;
    v = v == LOW ? HIGH : LOW;
  }
  return v;
}

struct StubSerial {
  void begin(unsigned long) {}
  int available() { return (int)stub::rx.size(); }
  int read() {
    if (stub::rx.empty()) return -1;
    int c = (uint8_t)stub::rx[0];
    stub::rx.erase(0, 1);
    return c;
  }
  void print(const char* s) { stub::tx += s; }
};
extern StubSerial Serial;
