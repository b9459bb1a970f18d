// libFuzzer target for the daemon's request handling (daemon/calibration_service.h): every
// input is fed, line by line, to an in-process CalibrationService in each state (idle,
// capturing, calibrating, done, failed, verifying); lines starting with '!' are frames of
// fuzzed size, type and pixel format. The checks are in tools/fuzz/daemon_request_fuzz.h, which
// tests/daemon/daemon_request_corpus_test.cpp runs over the seed corpus in the normal build.
// Build with CXX=clang++ -DCALIBD_BUILD_FUZZ=ON and run, e.g.:
//   build-fuzz/tools/daemon_request_fuzz -max_total_time=300 -max_len=2048 -timeout=60
//       -dict=tools/fuzz/daemon_request.dict /tmp/corpus tests/fuzz_corpus/daemon_request
// (one command line). Each input builds six services (a few calibrations): expect tens of
// inputs per second, not thousands.
#include <cstdio>
#include <cstdlib>

#include <spdlog/spdlog.h>

#include "tools/fuzz/daemon_request_fuzz.h"

extern "C" int LLVMFuzzerInitialize(int* /*argc*/, char*** /*argv*/) {
  spdlog::set_level(spdlog::level::off);  // the daemon logs every transition
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string broken = calibd::fuzz::CheckDaemonRequestInput(data, size);
  if (!broken.empty()) {
    std::fprintf(stderr, "daemon request promise broken: %s\n", broken.c_str());
    std::abort();
  }
  return 0;
}
