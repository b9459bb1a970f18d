// Test support for the daemon's end-to-end tests (gtest): waiting on a subscribed client's
// event stream.
#pragma once

#include <chrono>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "protocol/control_client.h"

namespace calibd::testing {

// Reads events until one satisfies pred (returned) or the timeout passes (null). Every event
// read is appended to *seen. A broken event stream is a test failure (and null).
template <typename Pred>
nlohmann::json WaitForEvent(ControlClient& client, Pred pred, std::chrono::milliseconds timeout,
                            std::vector<nlohmann::json>* seen) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    nlohmann::json event;
    std::string error;
    if (client.NextEvent(&event, std::chrono::milliseconds(200), &error)) {
      seen->push_back(event);
      if (pred(event)) return event;
    } else if (!error.empty()) {
      ADD_FAILURE() << "event stream: " << error;
      return nullptr;
    }
  }
  return nullptr;
}

}  // namespace calibd::testing
