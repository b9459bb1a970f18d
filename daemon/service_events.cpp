#include "daemon/service_events.h"

namespace calibd {

void EventQueue::Queue(std::string kind, nlohmann::json data) {
  std::lock_guard lock(mu_);
  queued_.emplace_back(std::move(kind), std::move(data));
}

void EventQueue::Flush() {
  std::lock_guard flush_lock(flush_mu_);
  std::vector<std::pair<std::string, nlohmann::json>> events;
  {
    std::lock_guard lock(mu_);
    events.swap(queued_);
  }
  if (!sink_) return;
  for (const auto& [kind, data] : events) sink_(kind, data);
}

size_t EventQueue::Pending() const {
  std::lock_guard lock(mu_);
  return queued_.size();
}

}  // namespace calibd
