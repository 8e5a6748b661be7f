#pragma once
// Host stand-in for avr/wdt.h (tests only): the timeout set last is kept in stub::wdt_timeout.
#define WDTO_250MS 4
#define WDTO_2S 7
namespace stub {
extern int wdt_timeout;
}
inline void wdt_enable(int t) { stub::wdt_timeout = t; }
inline void wdt_reset() {}
