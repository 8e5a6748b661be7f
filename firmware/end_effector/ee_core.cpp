// See ee_core.h.  Every branch here has a twin in leafkit/device/firmware_sim.py (class Core).
#include "ee_core.h"

#include <stdio.h>
#include <string.h>

#include "ee_config.h"

namespace ee {

const char kFirmware[] = "1.0";

static const char* const kCommands[] = {"HELLO", "STATUS", "HOME", "PUNCH", "ADVANCE", "SAMPLE", "NEWTRAY", "STOP"};
static const char* const kErrorNames[] = {"", "BAD_CHECKSUM", "BAD_FRAME", "UNKNOWN_CMD", "BAD_ARG", "BUSY",
                                          "NOT_HOMED", "LID_OPEN", "TRAY_FULL", "STALL", "HOLE_FILLED", "WRONG_HOLE"};

Config default_config() {
  Config c;
  c.holes = EE_HOLES;
  c.steps_per_hole = EE_STEPS_PER_HOLE;
  c.pulse_ms = EE_PULSE_MS;
  c.max_pulse_ms = EE_MAX_PULSE_MS;
  c.duty_pct = EE_DUTY_PCT;
  c.step_ms = EE_STEP_MS;
  c.has_home = EE_HAS_HOME;
  c.has_index = EE_HAS_INDEX;
  c.has_lid = EE_HAS_LID;
  return c;
}

// CRC-16/XMODEM (poly 0x1021, init 0), bit by bit: small and table-free for an 8-bit MCU.
uint16_t crc16(const uint8_t* data, size_t n) {
  uint16_t crc = 0;
  for (size_t i = 0; i < n; ++i) {
    crc ^= (uint16_t)data[i] << 8;
    for (uint8_t k = 0; k < 8; ++k) crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

// "$" body "*" CRC "\n" into out (kReplyMax bytes); body is at most kBodyMax bytes.
static const uint8_t kBodyMax = kReplyMax - 8;
static void frame(char* out, const char* body, int n) {
  if (n < 0 || n >= (int)kBodyMax) n = (int)kBodyMax - 1;
  snprintf(out, kReplyMax, "$%.*s*%04X\n", n, body, crc16((const uint8_t*)body, (size_t)n));
}

Core::Core(Hw& hw, const Config& cfg) : hw_(hw), cfg_(cfg) { reset_nv(); }

void Core::reset_nv() {
  memset(&nv_, 0, sizeof(nv_));
  nv_.magic = kMagic;
  nv_.tray = 1;
  nv_.hole = 1;
}

void Core::boot() {
  hw_.coil(false);
  hw_.enable(false);
  if (!hw_.load(nv_) || nv_.magic != kMagic || nv_.hole < 1 || nv_.hole > cfg_.holes) reset_nv();
  nv_.boots += 1;
  if (nv_.pending) {
    nv_.unc |= 1ul << (nv_.pending - 1);
    nv_.pending = 0;
  }
  hw_.save(nv_);
  homed_ = false;
  lost_ = false;
  last_on_ms_ = cfg_.max_pulse_ms;  // thermal guard: assume a full pulse just before the reset
  last_off_ms_ = hw_.now_ms();
  rx_len_ = 0;
  overflow_ = false;
  char f[64];
  snprintf(f, sizeof f, "fw=%s boots=%lu hole=%u unc=%lX", kFirmware, (unsigned long)nv_.boots, nv_.hole,
           (unsigned long)nv_.unc);
  reply_ok(0, "BOOT", f);
  hw_.send(out_);
}

void Core::receive(uint8_t b) {
  if (b == '\n') {
    uint8_t n = rx_len_;
    bool over = overflow_;
    rx_len_ = 0;
    overflow_ = false;
    if (over) {
      reply_err(0, BAD_FRAME);
      return;
    }
    if (n && rx_[n - 1] == '\r') --n;
    if (n) {
      rx_[n] = 0;
      handle(rx_, n);
    }
  } else if (b == '$') {  // a frame starts: drop whatever noise came before it
    rx_len_ = 0;
    overflow_ = false;
    rx_[rx_len_++] = (char)b;
  } else if (rx_len_ >= kMaxLine + 1) {
    overflow_ = true;
  } else {
    rx_[rx_len_++] = (char)b;
  }
}

void Core::reply_ok(uint16_t seq, const char* name, const char* fields) {
  char body[kBodyMax];
  int n = snprintf(body, sizeof body, "%u OK %s%s%s", seq, name, fields[0] ? " " : "", fields);
  frame(out_, body, n);
}

void Core::reply_err(uint16_t seq, Error code, const char* extra) {
  char body[kBodyMax];
  int n = snprintf(body, sizeof body, "%u ERR %u %s hole=%u%s%s", seq, (unsigned)code, kErrorNames[code], nv_.hole,
                   extra[0] ? " " : "", extra);
  frame(out_, body, n);
  hw_.send(out_);
}

static bool is_hex_upper(char c) { return (c >= '0' && c <= '9') || (c >= 'A' && c <= 'F'); }
static bool is_digit(char c) { return c >= '0' && c <= '9'; }

void Core::handle(const char* line, uint8_t n) {
  if (n > kMaxLine) return reply_err(0, BAD_FRAME);
  // words of the command, pointers into a local copy
  char buf[kMaxLine + 1];
  // a line of at most kMaxLine bytes holds at most kMaxLine / 2 + 1 words without empty ones
  const uint8_t kMaxWords = kMaxLine / 2 + 1;
  const char* words[kMaxWords];
  uint8_t nw = 0;
  uint16_t seq = 0;
  if (line[0] == '$') {
    int star = -1;
    for (int i = n - 1; i >= 0; --i)
      if (line[i] == '*') { star = i; break; }
    if (star < 1 || n - star - 1 != 4) return reply_err(0, BAD_FRAME);
    for (int i = star + 1; i < n; ++i)
      if (!is_hex_upper(line[i])) return reply_err(0, BAD_FRAME);
    uint16_t want = 0;
    for (int i = star + 1; i < n; ++i) want = (uint16_t)(want * 16 + (is_digit(line[i]) ? line[i] - '0' : line[i] - 'A' + 10));
    if (crc16((const uint8_t*)line + 1, (size_t)(star - 1)) != want) return reply_err(0, BAD_CHECKSUM);
    uint8_t blen = (uint8_t)(star - 1);
    for (uint8_t i = 0; i < blen; ++i) {
      char c = line[1 + i];
      if (c < 0x20 || c > 0x7E) return reply_err(0, BAD_FRAME);
    }
    memcpy(buf, line + 1, blen);
    buf[blen] = 0;
    // split on single spaces; empty words are an error (checked below)
    bool empty_word = false;
    char* p = buf;
    words[nw++] = p;
    for (uint8_t i = 0; i < blen; ++i) {
      if (buf[i] == ' ') {
        // only runs of spaces make more words than fit, and an empty word is a bad frame anyway
        if (nw == kMaxWords) return reply_err(0, BAD_FRAME);
        buf[i] = 0;
        words[nw++] = buf + i + 1;
      }
    }
    for (uint8_t w = 0; w < nw; ++w)
      if (!words[w][0]) empty_word = true;
    const char* s = words[0];
    size_t sl = strlen(s);
    if (sl == 0 || sl > 5) return reply_err(0, BAD_FRAME);
    unsigned long v = 0;
    for (size_t i = 0; i < sl; ++i) {
      if (!is_digit(s[i])) return reply_err(0, BAD_FRAME);
      v = v * 10 + (unsigned long)(s[i] - '0');
    }
    if (v > 65535ul) return reply_err(0, BAD_FRAME);
    if (nw < 2 || empty_word) return reply_err(0, BAD_FRAME);
    for (uint8_t w = 1; w < nw; ++w)
      for (const char* c = words[w]; *c; ++c)
        if (*c == '$' || *c == '*') return reply_err(0, BAD_FRAME);
    seq = (uint16_t)v;
    if (seq == 0) return reply_err(0, BAD_FRAME);
    // drop the sequence number: words[0] is the command from here on
    for (uint8_t w = 1; w < nw; ++w) words[w - 1] = words[w];
    --nw;
  } else {
    // a typed command: lower-case words, e.g. "status" or "punch 3".  Every byte of the line is
    // checked here, before it is cut into C strings: a NUL must not hide the bytes after it.
    for (uint8_t i = 0; i < n; ++i) {
      char c = line[i];
      if (!((c >= 'a' && c <= 'z') || is_digit(c) || c == ' ')) return reply_err(0, BAD_FRAME);
    }
    memcpy(buf, line, n);
    buf[n] = 0;
    words[nw++] = buf;
    for (uint8_t i = 0; i < n; ++i) {
      if (buf[i] == ' ') {
        if (nw == kMaxWords) return reply_err(0, BAD_FRAME);  // runs of spaces: empty words
        buf[i] = 0;
        words[nw++] = buf + i + 1;
      }
    }
    for (uint8_t w = 0; w < nw; ++w)  // every byte is a-z, a digit or a space (above): only empty words are left
      if (!words[w][0]) return reply_err(0, BAD_FRAME);
    for (const char* c = words[0]; *c; ++c)
      if (is_digit(*c)) return reply_err(0, BAD_FRAME);
    for (char* c = buf; *c; ++c)
      if (*c >= 'a' && *c <= 'z') *c = (char)(*c - 'a' + 'A');
  }
  const char* name = words[0];
  bool known = false;
  for (const char* k : kCommands)
    if (strcmp(k, name) == 0) known = true;
  if (!known) return reply_err(seq, UNKNOWN_CMD);
  // the command's words without the sequence number, as the replay cache compares them
  char text[kMaxLine + 1];
  text[0] = 0;
  for (uint8_t w = 0; w < nw; ++w) {
    if (w) strncat(text, " ", sizeof text - strlen(text) - 1);
    strncat(text, words[w], sizeof text - strlen(text) - 1);
  }
  if (seq && seq == nv_.last_seq && strcmp(text, nv_.last_cmd) == 0) {
    hw_.send(nv_.last_reply);
    return;
  }
  bool hole_cmd = !strcmp(name, "PUNCH") || !strcmp(name, "ADVANCE") || !strcmp(name, "SAMPLE");
  uint8_t hole_arg = 0;
  if (hole_cmd) {
    if (nw > 2) return reply_err(seq, BAD_ARG);
    if (nw == 2) {
      const char* a = words[1];
      size_t al = strlen(a);
      if (al == 0 || al > 2) return reply_err(seq, BAD_ARG);
      unsigned h = 0;
      for (size_t i = 0; i < al; ++i) {
        if (!is_digit(a[i])) return reply_err(seq, BAD_ARG);
        h = h * 10 + (unsigned)(a[i] - '0');
      }
      if (h < 1 || h > cfg_.holes) return reply_err(seq, BAD_ARG);
      hole_arg = (uint8_t)h;
    }
  } else if (nw > 1) {
    return reply_err(seq, BAD_ARG);
  }
  run(seq, name, hole_arg, text);
}

bool Core::lid_closed() { return cfg_.has_lid ? hw_.lid_closed() : true; }

uint32_t Core::cool_ms() {
  uint32_t rest = last_on_ms_ * (uint32_t)(100 - cfg_.duty_pct) / cfg_.duty_pct;
  // elapsed time by unsigned difference: right across the wrap of millis() (every ~49.7 days)
  uint32_t since = hw_.now_ms() - last_off_ms_;
  return since < rest ? rest - since : 0;
}

void Core::punch() {
  nv_.pending = nv_.hole;
  hw_.save(nv_);  // the intent is in EEPROM before the coil fires
  uint16_t pulse = cfg_.pulse_ms < cfg_.max_pulse_ms ? cfg_.pulse_ms : cfg_.max_pulse_ms;
  hw_.coil(true);
  last_on_ms_ = pulse;
  hw_.delay_ms(pulse);
  hw_.coil(false);
  last_off_ms_ = hw_.now_ms();
  nv_.filled |= 1ul << (nv_.hole - 1);
  nv_.pending = 0;
  hw_.save(nv_);
}

bool Core::move_holes(uint8_t n) {
  hw_.enable(true);
  for (uint8_t h = 0; h < n; ++h) {
    bool left = !cfg_.has_index;  // the index slot must open during the move and close at its end
    for (uint16_t s = 0; s < cfg_.steps_per_hole; ++s) {
      hw_.step();
      hw_.delay_ms(cfg_.step_ms);
      if (cfg_.has_index && !hw_.index_switch()) left = true;
    }
    if (cfg_.has_index && !(left && hw_.index_switch())) {
      homed_ = false;
      lost_ = true;
      return false;
    }
  }
  return true;
}

void Core::run(uint16_t seq, const char* name, uint8_t hole_arg, const char* text) {
  char f[96];
  if (!strcmp(name, "HELLO")) {
    snprintf(f, sizeof f, "fw=%s proto=%u holes=%u sph=%u last=%u boots=%lu hole=%u", kFirmware, kProtocol,
             cfg_.holes, cfg_.steps_per_hole, nv_.last_seq, (unsigned long)nv_.boots, nv_.hole);
    reply_ok(seq, "HELLO", f);
    hw_.send(out_);
    return;
  }
  if (!strcmp(name, "STATUS")) {
    snprintf(f, sizeof f, "tray=%u hole=%u filled=%lX unc=%lX homed=%u lid=%u cool=%lu boots=%lu", nv_.tray,
             nv_.hole, (unsigned long)nv_.filled, (unsigned long)nv_.unc, homed_ ? 1u : 0u, lid_closed() ? 1u : 0u,
             (unsigned long)cool_ms(), (unsigned long)nv_.boots);
    reply_ok(seq, "STATUS", f);
    hw_.send(out_);
    return;
  }
  // refusals change nothing and are not kept for replay
  bool stop = !strcmp(name, "STOP"), home = !strcmp(name, "HOME"), newtray = !strcmp(name, "NEWTRAY");
  bool punching = !strcmp(name, "PUNCH") || !strcmp(name, "SAMPLE");
  if (!stop) {
    if (!lid_closed()) return reply_err(seq, LID_OPEN);
    if (!home) {
      if (!homed_) return reply_err(seq, NOT_HOMED);
      if (punching) {
        if (used() == cfg_.all_holes()) return reply_err(seq, TRAY_FULL);
        if (hole_arg && hole_arg != nv_.hole) return reply_err(seq, WRONG_HOLE);
        if ((used() >> (nv_.hole - 1)) & 1ul) return reply_err(seq, HOLE_FILLED);
        uint32_t cool = cool_ms();
        if (cool > 0) {
          char w[24];
          snprintf(w, sizeof w, "wait=%lu", (unsigned long)cool);
          return reply_err(seq, BUSY, w);
        }
      } else if (!newtray) {  // ADVANCE
        if (hole_arg && hole_arg != nv_.hole) return reply_err(seq, WRONG_HOLE);
        if (nv_.hole >= cfg_.holes) return reply_err(seq, TRAY_FULL);
      }
    }
  }
  // run it; out_ holds the reply afterwards
  bool err = false;
  char extra[24] = "";
  Error code = STALL;
  if (home) {
    bool ok = true;
    if (cfg_.has_home) {
      hw_.enable(true);
      uint16_t budget = (uint16_t)(cfg_.steps_per_rev() + cfg_.steps_per_hole);
      while (!hw_.home_switch()) {
        if (budget == 0) { ok = false; break; }
        hw_.step();
        hw_.delay_ms(cfg_.step_ms);
        --budget;
      }
      if (ok) {
        homed_ = true;
        ok = move_holes((uint8_t)(nv_.hole - 1));
      }
      if (!ok) homed_ = false;
    } else if (lost_) {
      ok = false;
    }
    if (ok) {
      homed_ = true;
      lost_ = false;
      snprintf(f, sizeof f, "hole=%u", nv_.hole);
      reply_ok(seq, "HOME", f);
    } else {
      err = true;
    }
  } else if (!strcmp(name, "PUNCH")) {
    punch();
    snprintf(f, sizeof f, "hole=%u", nv_.hole);
    reply_ok(seq, "PUNCH", f);
  } else if (!strcmp(name, "ADVANCE")) {
    if (move_holes(1)) {
      nv_.hole += 1;
      snprintf(f, sizeof f, "hole=%u", nv_.hole);
      reply_ok(seq, "ADVANCE", f);
    } else {
      err = true;
    }
  } else if (!strcmp(name, "SAMPLE")) {
    uint8_t punched = nv_.hole;
    punch();
    if (punched == cfg_.holes) {
      snprintf(f, sizeof f, "punched=%u hole=%u full=1", punched, nv_.hole);
      reply_ok(seq, "SAMPLE", f);
    } else if (move_holes(1)) {
      nv_.hole += 1;
      snprintf(f, sizeof f, "punched=%u hole=%u", punched, nv_.hole);
      reply_ok(seq, "SAMPLE", f);
    } else {
      err = true;
      snprintf(extra, sizeof extra, "punched=%u", punched);
    }
  } else if (newtray) {
    if (move_holes((uint8_t)((cfg_.holes - nv_.hole + 1) % cfg_.holes))) {
      nv_.tray += 1;
      nv_.hole = 1;
      nv_.filled = 0;
      nv_.unc = 0;
      snprintf(f, sizeof f, "tray=%u hole=1", nv_.tray);
      reply_ok(seq, "NEWTRAY", f);
    } else {
      err = true;
    }
  } else {  // STOP
    hw_.coil(false);
    hw_.enable(false);
    homed_ = false;
    snprintf(f, sizeof f, "hole=%u", nv_.hole);
    reply_ok(seq, "STOP", f);
  }
  if (err) {
    // build the STALL reply without sending it yet (it is kept like any executed command's reply)
    char body[kBodyMax];
    int n = snprintf(body, sizeof body, "%u ERR %u %s hole=%u%s%s", seq, (unsigned)code, kErrorNames[code], nv_.hole,
                     extra[0] ? " " : "", extra);
    frame(out_, body, n);
  }
  if (seq) {  // typed commands (seq 0) are not kept: they must not evict the host's last command
    nv_.last_seq = seq;
    strncpy(nv_.last_cmd, text, sizeof nv_.last_cmd - 1);
    nv_.last_cmd[sizeof nv_.last_cmd - 1] = 0;
    strncpy(nv_.last_reply, out_, sizeof nv_.last_reply - 1);
    nv_.last_reply[sizeof nv_.last_reply - 1] = 0;
  }
  hw_.save(nv_);
  hw_.send(out_);
}

}  // namespace ee
