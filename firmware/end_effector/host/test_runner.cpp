// Host test runner for the firmware core: reads directives on stdin, drives ee::Core on a
// simulated tray, prints every line the core sends, then "~" after each directive.
// Built and driven by tests/test_firmware_vectors.py with the steps of protocol_vectors.json:
//
//   case NAME | config k=v ... | nv k=v ... | phys N | boot | send HEX | wait MS | lid 0|1
//   stall N | cut N | world | crc HEX
//
// g++ -std=c++17 -I.. host/test_runner.cpp ee_core.cpp -o ee_test_runner
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include "../ee_core.h"

struct Cut {};  // power is cut in the middle of a command

struct FakeHw : ee::Hw {
  ee::Config cfg;
  uint32_t t = 0;
  int phys = 0;                 // shaft position in steps (0: hole 1 under the punch)
  std::vector<int> discs;       // leaf discs per hole
  int misplaced = 0;
  bool lid = true, coil_on = false, have_flash = false;
  int stall_steps = 0;
  int cut_in = -1;              // hardware calls until the power is cut (-1: never)
  ee::Nv flash{};
  void tick() {
    if (cut_in >= 0) {
      if (cut_in == 0) {
        cut_in = -1;
        coil_on = false;
        throw Cut();
      }
      --cut_in;
    }
  }
  uint32_t now_ms() override { return t; }
  void delay_ms(uint32_t ms) override { t += ms; }
  void coil(bool on) override {
    tick();
    if (on && !coil_on) {
      coil_on = true;
      int spr = cfg.steps_per_rev(), sph = cfg.steps_per_hole, pos = phys % spr;
      if (pos % sph == 0) discs[pos / sph] += 1; else ++misplaced;
    } else if (!on) {
      coil_on = false;
    }
  }
  void enable(bool) override {}
  void step() override {
    tick();
    if (stall_steps > 0) --stall_steps; else phys = (phys + 1) % cfg.steps_per_rev();
  }
  bool home_switch() override { return phys % cfg.steps_per_rev() == 0; }
  bool index_switch() override { return phys % cfg.steps_per_hole == 0; }
  bool lid_closed() override { return lid; }
  bool load(ee::Nv& nv) override {
    if (!have_flash) return false;
    nv = flash;
    return true;
  }
  void save(const ee::Nv& nv) override {
    tick();
    flash = nv;
    have_flash = true;
  }
  void send(const char* line) override {
    std::string s(line);
    while (!s.empty() && (s.back() == '\n' || s.back() == '\r')) s.pop_back();
    std::cout << s << "\n";
  }
};

static std::string unhex(const std::string& h) {
  std::string out;
  for (size_t i = 0; i + 1 < h.size(); i += 2) out.push_back((char)strtol(h.substr(i, 2).c_str(), nullptr, 16));
  return out;
}

static bool kv(const std::string& tok, std::string& k, std::string& v) {
  size_t eq = tok.find('=');
  if (eq == std::string::npos) return false;
  k = tok.substr(0, eq);
  v = tok.substr(eq + 1);
  return true;
}

int main() {
  FakeHw* hw = nullptr;
  ee::Core* core = nullptr;
  std::string line;
  auto fresh = [&](const ee::Config& cfg) {
    delete core;
    delete hw;
    hw = new FakeHw();
    hw->cfg = cfg;
    hw->discs.assign(cfg.holes, 0);
    core = new ee::Core(*hw, cfg);
  };
  auto boot = [&]() {
    hw->cut_in = -1;
    core->boot();
  };
  fresh(ee::default_config());
  while (std::getline(std::cin, line)) {
    std::istringstream in(line);
    std::string cmd, tok, k, v;
    in >> cmd;
    if (cmd == "case") {
      fresh(ee::default_config());
    } else if (cmd == "config") {
      ee::Config c = ee::default_config();
      while (in >> tok) {
        if (!kv(tok, k, v)) continue;
        long x = strtol(v.c_str(), nullptr, 10);
        if (k == "holes") c.holes = (uint8_t)x;
        else if (k == "sph") c.steps_per_hole = (uint16_t)x;
        else if (k == "pulse_ms") c.pulse_ms = (uint16_t)x;
        else if (k == "max_pulse_ms") c.max_pulse_ms = (uint16_t)x;
        else if (k == "duty_pct") c.duty_pct = (uint8_t)x;
        else if (k == "step_ms") c.step_ms = (uint16_t)x;
        else if (k == "has_home") c.has_home = x != 0;
        else if (k == "has_index") c.has_index = x != 0;
        else if (k == "has_lid") c.has_lid = x != 0;
      }
      fresh(c);
    } else if (cmd == "nv") {
      ee::Nv nv{};
      if (hw->have_flash) nv = hw->flash;
      nv.magic = ee::kMagic;
      if (!hw->have_flash) { nv.tray = 1; nv.hole = 1; }
      while (in >> tok) {
        if (!kv(tok, k, v)) continue;
        if (k == "tray") nv.tray = (uint16_t)strtoul(v.c_str(), nullptr, 10);
        else if (k == "hole") nv.hole = (uint8_t)strtoul(v.c_str(), nullptr, 10);
        else if (k == "filled") nv.filled = (uint32_t)strtoul(v.c_str(), nullptr, 16);
        else if (k == "unc") nv.unc = (uint32_t)strtoul(v.c_str(), nullptr, 16);
        else if (k == "pending") nv.pending = (uint8_t)strtoul(v.c_str(), nullptr, 10);
        else if (k == "boots") nv.boots = (uint32_t)strtoul(v.c_str(), nullptr, 10);
        else if (k == "last_seq") nv.last_seq = (uint16_t)strtoul(v.c_str(), nullptr, 10);
      }
      hw->flash = nv;
      hw->have_flash = true;
    } else if (cmd == "phys") {
      in >> hw->phys;
    } else if (cmd == "boot") {
      boot();
    } else if (cmd == "send") {
      std::string hex;
      in >> hex;
      std::string bytes = unhex(hex);
      try {
        for (char c : bytes) core->receive((uint8_t)c);
      } catch (const Cut&) {
        boot();
      }
      hw->cut_in = -1;
    } else if (cmd == "wait") {
      long ms;
      in >> ms;
      hw->t += (uint32_t)ms;
    } else if (cmd == "lid") {
      int x;
      in >> x;
      hw->lid = x != 0;
    } else if (cmd == "stall") {
      in >> hw->stall_steps;
    } else if (cmd == "cut") {
      in >> hw->cut_in;
    } else if (cmd == "world") {
      std::cout << "world phys=" << hw->phys << " discs=";
      for (size_t i = 0; i < hw->discs.size(); ++i) std::cout << (i ? "," : "") << hw->discs[i];
      std::cout << " misplaced=" << hw->misplaced << "\n";
    } else if (cmd == "crc") {
      std::string hex;
      in >> hex;
      std::string bytes = unhex(hex);
      char buf[8];
      snprintf(buf, sizeof buf, "%04X", ee::crc16((const uint8_t*)bytes.data(), bytes.size()));
      std::cout << "crc " << buf << "\n";
    }
    std::cout << "~" << std::endl;
  }
  delete core;
  delete hw;
  return 0;
}
