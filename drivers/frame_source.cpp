#include "drivers/frame_source.h"

#include <cstdio>

namespace calibd {

const char* SourceStateName(SourceState state) {
  return internal::NameOf(kSourceStateNames, state);
}

const char* WaitStatusName(WaitStatus status) { return internal::NameOf(kWaitStatusNames, status); }

std::string SourceStatistics::BriefReport() const {
  char text[512];
  std::snprintf(text, sizeof(text),
                "completed %llu, incomplete %llu, underruns %llu, resent packets %llu, missing "
                "packets %llu, delivered %llu, skipped %llu, unreadable %llu, disconnects %llu, "
                "reconnects %llu, rate %.2f Hz",
                static_cast<unsigned long long>(num_completed),
                static_cast<unsigned long long>(num_incomplete),
                static_cast<unsigned long long>(num_underruns),
                static_cast<unsigned long long>(num_resent_packets),
                static_cast<unsigned long long>(num_missing_packets),
                static_cast<unsigned long long>(num_delivered),
                static_cast<unsigned long long>(num_skipped),
                static_cast<unsigned long long>(num_unreadable),
                static_cast<unsigned long long>(num_disconnects),
                static_cast<unsigned long long>(num_reconnects), frame_rate_hz);
  return text;
}

int64_t SteadyNowNs() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

}  // namespace calibd
