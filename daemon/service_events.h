// The daemon's outgoing events, in order: every piece of the service (the state machine, the
// capture pipeline, the calibration and verification workers) queues an event where it
// happens, and whoever queued flushes once it holds no service lock. Flush() hands the events
// to the sink (ControlServer::Publish in the daemon) in the order they were queued, one flush
// at a time, so two threads flushing never reorder them.
//
// Locks: mu_ guards the queue and is a leaf (held only to append or swap); flush_mu_ is held
// across the sink calls, so Flush() must not be called with the service mutex held (the sink
// never calls back into the service).
#pragma once

#include <functional>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

namespace calibd {

class EventQueue {
 public:
  // Receives every event (kind, data); must not block for long and must not call back into
  // the service. May be empty (events are then dropped at Flush).
  using Sink = std::function<void(const std::string& kind, const nlohmann::json& data)>;

  explicit EventQueue(Sink sink) : sink_(std::move(sink)) {}

  // Any thread, any lock held.
  void Queue(std::string kind, nlohmann::json data);
  // Sends what is queued. Any thread holding no service lock.
  void Flush();
  // Events queued and not yet flushed (tests).
  size_t Pending() const;

 private:
  Sink sink_;
  mutable std::mutex mu_;
  std::vector<std::pair<std::string, nlohmann::json>> queued_;
  std::mutex flush_mu_;
};

}  // namespace calibd
