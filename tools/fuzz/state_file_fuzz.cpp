// libFuzzer target for the state directory's readers (daemon/state_store.h). Build with
// CXX=clang++ -DCALIBD_BUILD_FUZZ=ON and run, e.g.:
//   build-fuzz/tools/state_file_fuzz -max_total_time=300 -max_len=8192
//       /tmp/corpus tests/fuzz_corpus/state_file
// (one command line).
// The input is one state file: its first byte picks the kind ('s' session.json, 'c'
// candidate.json, 'a' the active history/<id>/calibration.json, 't' verification_trend.json,
// 'i' history/index.json; any other byte by its value modulo 5 in that order), the rest are
// the file's bytes. Each input gets a fresh state directory holding the file where the daemon
// finds it (for 'a' and 'i' beside an intact older calibration, so a damaged active one has
// something to fall back on), then StateStore::Open and the kind's Load. Besides crashes and
// sanitizer findings, it checks the store's promises and aborts when one is broken: nothing
// throws; a file is either loaded, and then passes its codec, or refused with an error that
// names it and quotes no raw byte, and is set aside with its bytes intact, never deleted.
// tests/daemon/state_file_corpus_test.cpp runs the seed corpus through the same checks.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <string_view>
#include <vector>

#include "core/calibration_document.h"
#include "core/capture_scheduler.h"
#include "daemon/state_store.h"

namespace calibd {
namespace state_file_fuzz {

namespace fs = std::filesystem;
using json = nlohmann::json;

// The two calibrations of the history: `kOlder` intact, `kActive` the one the input replaces.
inline constexpr const char* kOlder = "20261213T181500.000Z";
inline constexpr const char* kActive = "20261213T181600.000Z";

inline json IntactCalibration(const std::string& id, double rms_px) {
  return {{"schema", "calibd.calibration/1"},
          {"id", id},
          {"activated_at", "2026-12-13T18:15:00.000Z"},
          {"image_size", {1624, 1234}},
          {"board", {{"cols", 11}, {"rows", 8}, {"square_mm", 30.0}}},
          {"intrinsics", {{"fx", 1200.0}, {"fy", 1200.0}, {"cx", 812.0}, {"cy", 617.0}}},
          {"free_parameters", {"fx", "fy", "cx", "cy"}},
          {"rms_px", rms_px},
          {"verdict", "pass"}};
}

inline void WriteBytes(const std::string& path, std::string_view bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

inline std::string ReadBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

inline void WriteFolder(const std::string& dir, const std::string& id,
                        std::string_view json_bytes) {
  const std::string folder = dir + "/history/" + id;
  fs::create_directories(folder);
  WriteBytes(folder + "/calibration.json", json_bytes);
  WriteBytes(folder + "/calibration.yaml", "%YAML:1.0\n---\n# calibd calibration id: " + id + "\n");
  WriteBytes(folder + "/complete", id + "\n");
}

// Printable ASCII only: the store escapes the bytes it quotes.
inline bool Printable(const std::string& text) {
  for (char c : text) {
    if (c < 0x20 || c >= 0x7f) return false;
  }
  return true;
}

// The only entry named `prefix`* in `dir`, or "".
inline std::string OnlyEntryStartingWith(const std::string& dir, const std::string& prefix) {
  std::string found;
  int n = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    const std::string name = e.path().filename().string();
    if (name.rfind(prefix, 0) == 0) {
      found = dir + "/" + name;
      ++n;
    }
  }
  return n == 1 ? found : "";
}

// After a refused Load: the error names the file, quotes nothing raw, and the bytes went
// aside whole.
inline std::string CheckSetAside(const std::string& path, std::string_view bytes,
                                 const std::string& error) {
  if (error.empty()) return "refused without an error";
  if (error.find("'" + path + "'") == std::string::npos) return "error does not name the file";
  if (!Printable(error)) return "error quotes raw bytes: " + EscapeForMessage(error, 200);
  if (error.size() > 4096) return "error of " + std::to_string(error.size()) + " bytes";
  if (fs::exists(path)) return "refused file left in place";
  const std::string name = fs::path(path).filename().string();
  const std::string aside = OnlyEntryStartingWith(fs::path(path).parent_path(), name + ".corrupt-");
  if (aside.empty()) return "refused file not set aside";
  if (ReadBytes(aside) != bytes) return "set-aside file lost bytes";
  return "";
}

inline std::string CheckKind(char kind, const std::string& dir, std::string_view bytes) {
  std::string error;
  if (kind == 'a' || kind == 'i') {
    WriteFolder(dir, kOlder, IntactCalibration(kOlder, 0.3).dump());
    if (kind == 'a') {
      WriteFolder(dir, kActive, bytes);
    } else {
      WriteFolder(dir, kActive, IntactCalibration(kActive, 0.2).dump());
      WriteBytes(dir + "/history/index.json", bytes);
    }
    fs::create_symlink(std::string("history/") + kActive, dir + "/active");
  }
  const std::string session = dir + "/session.json", candidate = dir + "/candidate.json",
                    trend = dir + "/verification_trend.json";
  if (kind == 's') WriteBytes(session, bytes);
  if (kind == 'c') WriteBytes(candidate, bytes);
  if (kind == 't') WriteBytes(trend, bytes);

  std::optional<StateStore> store = StateStore::Open(dir, &error);
  if (!store) return "Open failed: " + error;
  const StateStore::Recovery& recovery = store->recovery();
  for (const std::string& line : recovery.set_aside) {
    if (!Printable(line)) return "set-aside line quotes raw bytes";
  }
  if (!Printable(recovery.index_rebuilt)) return "index error quotes raw bytes";
  switch (kind) {
    case 's': {
      const std::optional<json> loaded = store->LoadSession(&error);
      if (!loaded) return CheckSetAside(session, bytes, error);
      std::string why;
      if (!CaptureScheduler::FromSessionJson(*loaded, &why)) return "loaded a bad session: " + why;
      return "";
    }
    case 'c': {
      const std::optional<json> loaded = store->LoadCandidate(&error);
      if (!loaded) return CheckSetAside(candidate, bytes, error);
      CalibrationDocument doc;
      if (!CalibrationDocumentFromJson(*loaded, &doc, &error)) {
        return "loaded a bad candidate: " + error;
      }
      return "";
    }
    case 't': {
      const std::optional<std::vector<json>> loaded = store->LoadVerificationTrend(&error);
      if (!loaded) return CheckSetAside(trend, bytes, error);
      for (const json& v : *loaded) {
        if (!v.is_object()) return "loaded a trend entry that is not an object";
        if (v.contains("verified_at") && !v["verified_at"].is_string()) return "bad verified_at";
      }
      return "";
    }
    case 'a': {
      const std::shared_ptr<const CalibrationDocument> active = store->Active();
      if (!active) return "nothing active although an intact calibration exists";
      const CalibrationDocument& doc = *active;
      if (doc.id == kActive) {  // the input was an intact calibration of that id
        if (!recovery.damaged_active.empty()) return "an intact active one was replaced";
        return store->HistorySize() == 2 ? "" : "history is not both calibrations";
      }
      if (doc.id != kOlder) return "active is neither calibration";
      if (recovery.damaged_active != kActive || recovery.active_now != kOlder) {
        return "the damaged active one is not reported as replaced";
      }
      if (recovery.set_aside.size() != 1) return "the damaged folder is not reported set aside";
      const std::string aside =
          OnlyEntryStartingWith(dir + "/history", std::string(kActive) + ".damaged-");
      if (aside.empty()) return "the damaged folder was not set aside";
      if (ReadBytes(aside + "/calibration.json") != bytes) return "the damaged folder lost bytes";
      if (store->HistorySize() != 1) return "history counts a damaged calibration";
      return "";
    }
    case 'i': {
      // Whatever the index held, the history is the two folders, and the index says so.
      const std::vector<ActivationRecord> history = store->History();
      if (history.size() != 2 || history[0].id != kActive || history[1].id != kOlder) {
        return "history differs from the folders";
      }
      if (!history[0].active || history[0].rms_px != 0.2) return "history entry wrong";
      const json index = json::parse(ReadBytes(dir + "/history/index.json"), nullptr, false);
      if (index.is_discarded() || !index.contains("entries") || index["entries"].size() != 2) {
        return "the index was not rewritten";
      }
      if (!recovery.index_rebuilt.empty()) {
        const std::string aside = OnlyEntryStartingWith(dir + "/history", "index.json.corrupt-");
        if (aside.empty() || ReadBytes(aside) != bytes) return "a bad index was not set aside";
      }
      return "";
    }
  }
  return "unknown kind";
}

// Empty when every promise holds for `data`; else which one broke.
inline std::string CheckStateFileInput(const uint8_t* data, size_t size) {
  if (size == 0) return "";
  static const std::string kKinds = "scati";
  const char first = static_cast<char>(data[0]);
  const char kind = kKinds.find(first) != std::string::npos ? first : kKinds[data[0] % 5];
  const std::string_view bytes(reinterpret_cast<const char*>(data) + 1, size - 1);
  // tmpfs when there is one: every input writes a few files.
  const std::string base = fs::exists("/dev/shm") ? "/dev/shm" : fs::temp_directory_path().string();
  const std::string dir = base + "/calibd_state_file_fuzz_" + std::to_string(::getpid());
  std::error_code ec;
  fs::remove_all(dir, ec);
  fs::create_directories(dir + "/history", ec);
  std::string broken;
  try {
    broken = CheckKind(kind, dir, bytes);
  } catch (const std::exception& e) {
    broken = std::string("exception: ") + EscapeForMessage(e.what(), 200);
  }
  fs::remove_all(dir, ec);
  return broken.empty() ? "" : std::string("kind '") + kind + "': " + broken;
}

}  // namespace state_file_fuzz
}  // namespace calibd

#ifndef CALIBD_FUZZ_NO_ENTRY_POINT
extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string broken = calibd::state_file_fuzz::CheckStateFileInput(data, size);
  if (!broken.empty()) {
    std::fprintf(stderr, "state file promise broken: %s\n", broken.c_str());
    std::abort();
  }
  return 0;
}
#endif
