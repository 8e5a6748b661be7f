// Protocol parser and state machine of the end effector, in plain C++ (no Arduino headers),
// so that the same code runs in the sketch and in the host tests (host/test_runner.cpp).
// leafkit/device/firmware_sim.py is its Python mirror; both pass protocol_vectors.json.
#pragma once
#include <stddef.h>
#include <stdint.h>

namespace ee {

const uint8_t kMaxLine = 96;     // bytes of a line without its end
const uint8_t kReplyMax = 128;
const uint16_t kMagic = 0xEE01;
extern const char kFirmware[];   // "1.0"
const uint8_t kProtocol = 1;

enum Error : uint8_t {
  BAD_CHECKSUM = 1, BAD_FRAME = 2, UNKNOWN_CMD = 3, BAD_ARG = 4, BUSY = 5, NOT_HOMED = 6,
  LID_OPEN = 7, TRAY_FULL = 8, STALL = 9, HOLE_FILLED = 10, WRONG_HOLE = 11,
};

// What lives in EEPROM.
struct Nv {
  uint16_t magic;
  uint16_t tray;
  uint8_t hole;          // 1..holes, under the punch
  uint32_t filled;       // bit i: hole i+1 holds a sample
  uint32_t unc;          // bit i: a punch at hole i+1 was cut by a reset
  uint8_t pending;       // hole being punched (0: none)
  uint16_t last_seq;     // replay cache: the last framed command that changed state ...
  char last_cmd[kMaxLine + 1];
  char last_reply[kReplyMax];  // ... and its reply, sent again for the same seq and words
  uint32_t boots;
};

struct Config {
  uint8_t holes;
  uint16_t steps_per_hole;
  uint16_t pulse_ms, max_pulse_ms;
  uint8_t duty_pct;
  uint16_t step_ms;
  bool has_home, has_index, has_lid;
  uint32_t all_holes() const { return holes >= 32 ? 0xFFFFFFFFul : ((1ul << holes) - 1); }
  uint16_t steps_per_rev() const { return (uint16_t)(steps_per_hole * holes); }
};

Config default_config();  // from ee_config.h

// The pins, the clock and the EEPROM; the sketch and the host runner implement it.
class Hw {
 public:
  virtual ~Hw() {}
  virtual uint32_t now_ms() = 0;
  virtual void delay_ms(uint32_t ms) = 0;
  virtual void coil(bool on) = 0;
  virtual void enable(bool on) = 0;   // stepper driver EN
  virtual void step() = 0;            // one step forward (DIR fixed)
  virtual bool home_switch() = 0;
  virtual bool index_switch() = 0;
  virtual bool lid_closed() = 0;
  virtual bool load(Nv& nv) = 0;      // false: nothing valid stored
  virtual void save(const Nv& nv) = 0;
  virtual void send(const char* line) = 0;  // one reply line, with its '\n'
};

uint16_t crc16(const uint8_t* data, size_t n);  // CRC-16/XMODEM

class Core {
 public:
  Core(Hw& hw, const Config& cfg);
  void boot();
  void receive(uint8_t b);                  // feed one received byte
  void handle(const char* line, uint8_t n); // one complete line (without '\n')
  const Nv& nv() const { return nv_; }
  bool homed() const { return homed_; }

 private:
  Hw& hw_;
  Config cfg_;
  Nv nv_;
  bool homed_ = false, lost_ = false;
  uint32_t last_on_ms_ = 0, last_off_ms_ = 0;
  char rx_[kMaxLine + 2];
  uint8_t rx_len_ = 0;
  bool overflow_ = false;
  char out_[kReplyMax];

  void reset_nv();
  uint32_t cool_ms();
  bool lid_closed();
  uint32_t used() const { return nv_.filled | nv_.unc; }
  void reply_ok(uint16_t seq, const char* name, const char* fields);
  void reply_err(uint16_t seq, Error code, const char* extra = "");
  void punch();
  bool move_holes(uint8_t n);
  // each returns true if it produced out_ by running (to be cached), false on a refusal already sent
  void run(uint16_t seq, const char* name, uint8_t hole_arg, const char* text);
};

}  // namespace ee
