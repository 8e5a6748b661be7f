// Host stand-in for the AVR EEPROM library: 1 KiB kept in a file between runs (tests only).
#pragma once
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define E2END 0x3FF

namespace stub {
extern uint8_t eeprom[E2END + 1];
extern long eeprom_writes;
}

struct StubEEPROM {
  template <typename T> T& get(int addr, T& v) {
    memcpy(&v, stub::eeprom + addr, sizeof(T));
    return v;
  }
  template <typename T> const T& put(int addr, const T& v) {
    const uint8_t* p = reinterpret_cast<const uint8_t*>(&v);
    for (size_t i = 0; i < sizeof(T); ++i)
      if (stub::eeprom[addr + i] != p[i]) {  // update semantics: only changed bytes are written
        stub::eeprom[addr + i] = p[i];
        ++stub::eeprom_writes;
      }
    return v;
  }
};
extern StubEEPROM EEPROM;
