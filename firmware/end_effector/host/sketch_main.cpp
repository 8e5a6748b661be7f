// Runs end_effector.ino on the host with arduino_stub/: setup(), then each stdin line is sent to
// the board (lines starting with '!' are directives: "!wait MS", "!lid 0|1", "!glitch PIN N"),
// loop() runs until the input is consumed, and everything the board printed goes to stdout.
// EEPROM lives in argv[1].
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>

#include "Arduino.h"
#include "EEPROM.h"

namespace stub {
uint32_t clock_ms = 0;
int pins[32] = {0};
long steps = 0;
bool lid_open = false;
std::string rx, tx;
uint8_t eeprom[E2END + 1];
long eeprom_writes = 0;
int wdt_timeout = -1;
long coil_unguarded = 0;
uint32_t coil_on_at = 0, coil_max_ms = 0;
int glitch_pin = -1, glitch_reads = 0;
}  // namespace stub
StubSerial Serial;
StubEEPROM EEPROM;

void setup();
void loop();

int main(int argc, char** argv) {
  const char* path = argc > 1 ? argv[1] : nullptr;
  memset(stub::eeprom, 0xFF, sizeof stub::eeprom);  // an erased AVR EEPROM reads 0xFF
  if (path) {
    if (FILE* f = fopen(path, "rb")) {
      size_t n = fread(stub::eeprom, 1, sizeof stub::eeprom, f);
      (void)n;
      fclose(f);
    }
    if (FILE* f = fopen((std::string(path) + ".steps").c_str(), "r")) {
      if (fscanf(f, "%ld", &stub::steps) != 1) stub::steps = 0;
      fclose(f);
    }
  }
  setup();
  std::string line;
  while (std::getline(std::cin, line)) {
    if (line.rfind("!wait ", 0) == 0) {
      stub::clock_ms += (uint32_t)atol(line.c_str() + 6);
    } else if (line.rfind("!lid ", 0) == 0) {
      stub::lid_open = line[5] == '0';
    } else if (line.rfind("!glitch ", 0) == 0) {  // "!glitch PIN N": N reads of PIN read wrong
      if (sscanf(line.c_str() + 8, "%d %d", &stub::glitch_pin, &stub::glitch_reads) != 2) stub::glitch_reads = 0;
    } else {
      stub::rx += line + "\n";
      while (!stub::rx.empty()) loop();
    }
  }
  std::cout << stub::tx;
  std::cerr << "eeprom_writes=" << stub::eeprom_writes << " steps=" << stub::steps
            << " coil_unguarded=" << stub::coil_unguarded << " coil_max_ms=" << stub::coil_max_ms << "\n";
  if (path) {
    if (FILE* f = fopen(path, "wb")) {
      fwrite(stub::eeprom, 1, sizeof stub::eeprom, f);
      fclose(f);
    }
    if (FILE* f = fopen((std::string(path) + ".steps").c_str(), "w")) {
      fprintf(f, "%ld\n", stub::steps);
      fclose(f);
    }
  }
  return 0;
}
