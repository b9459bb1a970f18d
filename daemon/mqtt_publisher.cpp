// The MQTT client's thread runs libmosquitto's external loop (mosquitto_loop_read/write/misc
// on the client's socket, polled beside an eventfd) instead of mosquitto_loop_start, so that
// one thread owns the mosquitto handle, the backoff is ours, and a publish call from the
// service only appends to our queues and wakes the thread.
#include "daemon/mqtt_publisher.h"

#include <mosquitto.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <deque>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <thread>
#include <utility>

#include <spdlog/spdlog.h>

#include "daemon/service_status.h"

namespace calibd {
namespace {

using Clock = std::chrono::steady_clock;

// libmosquitto's global state (the TLS library, the random source) is set up once per
// process and never torn down: other clients (tests) may still use it.
void InitLibraryOnce() {
  static std::once_flag once;
  std::call_once(once, [] { mosquitto_lib_init(); });
}

std::string MosquittoError(int rc) {
  if (rc == MOSQ_ERR_ERRNO) return std::strerror(errno);
  return mosquitto_strerror(rc);
}

struct Message {
  enum class Kind { kReply, kRetained, kEvent, kPeriodic };
  Kind kind = Kind::kEvent;
  std::string subtopic;
  std::string payload;
  bool retain() const { return kind == Kind::kRetained; }
};

}  // namespace

std::vector<std::string> MqttOptions::Validate() const {
  std::vector<std::string> errors;
  if (host.empty()) errors.push_back("host: must not be empty");
  if (port < 1 || port > 65535)
    errors.push_back("port = " + std::to_string(port) + ": must be in [1, 65535]");
  if (client_id.empty()) errors.push_back("client_id: must not be empty");
  if (topic_prefix.empty()) errors.push_back("topic_prefix: must not be empty");
  if (keepalive_s < 5 || keepalive_s > 3600) {
    errors.push_back("keepalive_s = " + std::to_string(keepalive_s) + ": must be in [5, 3600]");
  }
  if (qos < 0 || qos > 2) errors.push_back("qos = " + std::to_string(qos) + ": must be 0, 1 or 2");
  if (tls_cert_file.empty() != tls_key_file.empty()) {
    errors.push_back("tls_cert_file, tls_key_file: both or neither");
  }
  if (!tls_cert_file.empty() && tls_ca_file.empty()) {
    errors.push_back("tls_ca_file: required with a client certificate");
  }
  if (max_in_flight < 1) errors.push_back("max_in_flight: must be >= 1");
  if (max_queued_events < 1) errors.push_back("max_queued_events: must be >= 1");
  if (!(reconnect_initial_s > 0) || !(reconnect_max_s >= reconnect_initial_s)) {
    errors.push_back("reconnect_initial_s, reconnect_max_s: need 0 < initial <= max");
  }
  return errors;
}

struct MqttPublisher::Impl {
  MqttOptions options;
  Handler handler;
  std::weak_ptr<Impl> self;
  mosquitto* mosq = nullptr;
  int wake_fd = -1;
  std::thread thread;

  // Guarded by mu (a leaf lock).
  mutable std::mutex mu;
  std::map<std::string, std::string> retained;  // subtopic -> latest payload
  std::set<std::string> retained_dirty;         // to (re)publish
  std::deque<Message> events;
  std::optional<Message> periodic;
  std::deque<std::string> replies;  // from the handler, any thread
  bool stop = false;
  double linger_s = 1.0;
  Stats stats;

  // The client's thread only.
  bool connected = false;    // CONNACK accepted
  bool socket_open = false;  // a connection (attempt) is in progress or up
  // Handed to libmosquitto, not yet written (QoS 0) or acknowledged (QoS 1, 2), by mid; an
  // event among them goes back to the queue if the connection is lost first.
  struct InFlight {
    uint64_t seq = 0;  // handing order (mids wrap)
    Message message;
  };
  std::map<int, InFlight> in_flight;
  uint64_t next_seq = 0;
  bool recreate = false;  // the handle goes before the next attempt (see ConnectionLost)
  std::string refused;    // why the broker refused the last CONNECT ("" if it did not)
  double backoff_s = 0.0;
  Clock::time_point next_attempt{};
  std::string logged_error;  // the last failure logged (a broker away is logged once)

  ~Impl();

  std::string Topic(const std::string& subtopic) const {
    return options.topic_prefix + "/" + subtopic;
  }

  void Wake() const {
    const uint64_t one = 1;
    // A full counter (never: it would take 2^64 wakes) or EINTR only delays the wake to the
    // next poll timeout.
    [[maybe_unused]] const ssize_t n = ::write(wake_fd, &one, sizeof(one));
  }

  void NoteFailure(const std::string& why) {
    {
      std::lock_guard lock(mu);
      stats.last_error = why;
      stats.connected = false;
    }
    if (why != logged_error) {
      spdlog::warn("mqtt {}:{}: {} (retrying with backoff up to {} s)", options.host, options.port,
                   why, options.reconnect_max_s);
      logged_error = why;
    }
  }

  void ScheduleReconnect() {
    backoff_s = backoff_s <= 0 ? options.reconnect_initial_s
                               : std::min(backoff_s * 2.0, options.reconnect_max_s);
    next_attempt = Clock::now() + std::chrono::microseconds(static_cast<int64_t>(backoff_s * 1e6));
  }

  // libmosquitto keeps unacknowledged QoS 1 and 2 messages to send again after a reconnect;
  // against a broker that keeps stalling they would pile up there without bound. So the
  // handle is made anew for every connection, and what was in flight is ours to requeue:
  // events go back to the front of the queue in their order (delivered at least once),
  // retained topics are all published again anyway, periodic messages and replies are stale.
  void ConnectionLost(const std::string& why) {
    connected = false;
    socket_open = false;
    recreate = true;
    std::vector<InFlight> events_back;
    for (auto& [mid, f] : in_flight) {
      if (f.message.kind == Message::Kind::kEvent) events_back.push_back(std::move(f));
    }
    in_flight.clear();
    std::sort(events_back.begin(), events_back.end(),
              [](const InFlight& a, const InFlight& b) { return a.seq < b.seq; });
    {
      std::lock_guard lock(mu);
      stats.in_flight = 0;
      for (auto it = events_back.rbegin(); it != events_back.rend(); ++it) {
        events.push_front(std::move(it->message));
      }
      TrimEventsLocked();
    }
    NoteFailure(refused.empty() ? why : refused);
    refused.clear();
    ScheduleReconnect();
  }

  // A new handle with the will, the credentials, TLS and our callbacks. "" or why not.
  std::string CreateHandle() {
    if (mosq != nullptr) mosquitto_destroy(mosq);
    mosq = mosquitto_new(options.client_id.c_str(), /*clean_session=*/true, this);
    if (mosq == nullptr) return std::string("cannot create the client: ") + std::strerror(errno);
    mosquitto_int_option(mosq, MOSQ_OPT_PROTOCOL_VERSION, MQTT_PROTOCOL_V311);
    const std::string will_topic = Topic("availability");
    const std::string offline = AvailabilityPayload(false);
    if (int rc = mosquitto_will_set(mosq, will_topic.c_str(), static_cast<int>(offline.size()),
                                    offline.data(), options.qos, true);
        rc != MOSQ_ERR_SUCCESS) {
      return "last will on " + will_topic + ": " + MosquittoError(rc);
    }
    if (!options.username.empty()) {
      if (int rc =
              mosquitto_username_pw_set(mosq, options.username.c_str(), options.password.c_str());
          rc != MOSQ_ERR_SUCCESS) {
        return "username: " + MosquittoError(rc);
      }
    }
    if (!options.tls_ca_file.empty()) {
      if (int rc = mosquitto_tls_set(
              mosq, options.tls_ca_file.c_str(), nullptr,
              options.tls_cert_file.empty() ? nullptr : options.tls_cert_file.c_str(),
              options.tls_key_file.empty() ? nullptr : options.tls_key_file.c_str(), nullptr);
          rc != MOSQ_ERR_SUCCESS) {
        return "tls (ca_file " + options.tls_ca_file + "): " + MosquittoError(rc);
      }
    }
    mosquitto_connect_callback_set(
        mosq, [](mosquitto*, void* obj, int rc) { static_cast<Impl*>(obj)->OnConnect(rc); });
    mosquitto_disconnect_callback_set(
        mosq, [](mosquitto*, void* obj, int rc) { static_cast<Impl*>(obj)->OnDisconnect(rc); });
    mosquitto_publish_callback_set(
        mosq, [](mosquitto*, void* obj, int mid) { static_cast<Impl*>(obj)->OnPublish(mid); });
    mosquitto_message_callback_set(mosq, [](mosquitto*, void* obj, const mosquitto_message* m) {
      static_cast<Impl*>(obj)->OnMessage(m);
    });
    return "";
  }

  void TryConnect() {
    if (recreate) {
      recreate = false;
      if (const std::string why = CreateHandle(); !why.empty()) {
        ConnectionLost(why);
        return;
      }
    }
    const int rc =
        mosquitto_connect_async(mosq, options.host.c_str(), options.port, options.keepalive_s);
    if (rc != MOSQ_ERR_SUCCESS) {
      // Name resolution and an immediate refusal come back here; a refusal after the SYN
      // comes back from the socket.
      ConnectionLost("cannot connect: " + MosquittoError(rc));
      return;
    }
    socket_open = true;
  }

  // on_connect: the broker's CONNACK.
  void OnConnect(int rc) {
    if (rc != 0) {
      // Refused (bad credentials, client id): the broker closes the socket; try again later,
      // the operator may fix the broker side without restarting us.
      refused = std::string("the broker refused the connection: ") + mosquitto_connack_string(rc);
      return;
    }
    connected = true;
    backoff_s = 0;
    logged_error.clear();
    {
      std::lock_guard lock(mu);
      ++stats.connects;
      stats.connected = true;
      stats.last_error.clear();
      // Everything retained again: a broker that restarted without persistence lost it.
      for (const auto& [subtopic, payload] : retained) retained_dirty.insert(subtopic);
    }
    spdlog::info("mqtt connected to {}:{} as {}, topics {}/...", options.host, options.port,
                 options.client_id, options.topic_prefix);
    // First of all: online (the will says offline).
    Hand(Message{Message::Kind::kRetained, "availability", AvailabilityPayload(true)},
         /*force=*/true);
    if (options.commands) {
      const std::string cmd = Topic("cmd");
      const int sub = mosquitto_subscribe(mosq, nullptr, cmd.c_str(), options.qos);
      if (sub != MOSQ_ERR_SUCCESS)
        spdlog::warn("mqtt: cannot subscribe to {}: {}", cmd, MosquittoError(sub));
    }
  }

  void OnDisconnect(int rc) {
    if (rc == 0) return;  // ours (Stop)
    ConnectionLost(rc == MOSQ_ERR_KEEPALIVE ? "the broker did not answer within the keep-alive"
                                            : "connection lost: " + MosquittoError(rc));
  }

  void OnPublish(int mid) {
    in_flight.erase(mid);
    std::lock_guard lock(mu);
    stats.in_flight = in_flight.size();
  }

  void OnMessage(const mosquitto_message* m) {
    if (!options.commands || m == nullptr) return;
    {
      std::lock_guard lock(mu);
      ++stats.commands;
    }
    std::string_view line(static_cast<const char*>(m->payload),
                          m->payload == nullptr ? 0 : static_cast<size_t>(m->payloadlen));
    if (!line.empty() && line.back() == '\n') line.remove_suffix(1);
    if (line.size() > kMaxControlLineBytes) {
      QueueReply(ToControlReplyLine(ErrorReply(nullptr, LineTooLongError()), "null"));
      return;
    }
    const ParsedControlRequest parsed = ParseControlRequest(line);
    if (!parsed.ok) {
      QueueReply(ToControlReplyLine(ErrorReply(parsed.id, parsed.error), parsed.id_text));
      return;
    }
    const ControlRequest& request = parsed.request;
    if (request.command == ControlCommand::kSubscribe) {
      QueueReply(ToControlReplyLine(
          ErrorReply(request.id, {ControlErrorCode::kBadArgument,
                                  "subscribe is for the control socket: over MQTT the events are "
                                  "the topics " +
                                      options.topic_prefix + "/event/<kind>"}),
          request.id_text));
      return;
    }
    // The service may answer after the publisher is gone (a save finishing at shutdown).
    handler(request, [weak = self, id_text = request.id_text](nlohmann::json reply) {
      if (const std::shared_ptr<Impl> impl = weak.lock()) {
        impl->QueueReply(ToControlReplyLine(std::move(reply), id_text));
      }
    });
  }

  // Any thread: a reply to send on <prefix>/reply.
  void QueueReply(std::string line) {
    if (!line.empty() && line.back() == '\n') line.pop_back();
    {
      std::lock_guard lock(mu);
      if (stop) return;
      replies.push_back(std::move(line));
      TrimEventsLocked();
    }
    Wake();
  }

  // Events and replies past max_queued_events each: the oldest go, counted. Under mu.
  void TrimEventsLocked() {
    while (events.size() > options.max_queued_events) {
      events.pop_front();
      ++stats.events_dropped;
    }
    while (replies.size() > options.max_queued_events) {
      replies.pop_front();
      ++stats.events_dropped;
    }
  }

  // As every topic's payload (daemon/mqtt_telemetry.h): the envelope, then the state. The
  // will's time is when the connection it guards was made.
  std::string AvailabilityPayload(bool online) const {
    return nlohmann::json{{"schema", "calibd.mqtt.availability/1"},
                          {"instance", options.instance},
                          {"time", UtcNowIso()},
                          {"state", online ? "online" : "offline"}}
        .dump();
  }

  // Hands one message to libmosquitto; false when there is no room (the caller keeps it).
  bool Hand(const Message& m, bool force = false) {
    if (!connected || (!force && in_flight.size() >= options.max_in_flight)) return false;
    int mid = 0;
    const std::string topic = Topic(m.subtopic);
    const int rc = mosquitto_publish(mosq, &mid, topic.c_str(), static_cast<int>(m.payload.size()),
                                     m.payload.data(), options.qos, m.retain());
    if (rc != MOSQ_ERR_SUCCESS) {
      if (rc == MOSQ_ERR_NO_CONN || rc == MOSQ_ERR_CONN_LOST) {
        ConnectionLost("connection lost: " + MosquittoError(rc));
        return false;
      }
      // A payload the broker cannot take (MOSQ_ERR_PAYLOAD_SIZE, MOSQ_ERR_OVERSIZE_PACKET):
      // dropping it is the only way forward; say so.
      spdlog::warn("mqtt: {} not published: {}", topic, MosquittoError(rc));
      return true;
    }
    in_flight[mid] = InFlight{next_seq++, m};
    std::lock_guard lock(mu);
    stats.in_flight = in_flight.size();
    ++stats.published;
    return true;
  }

  // Hands over what is waiting, in order of importance, while there is room.
  void Drain() {
    for (;;) {
      if (!connected || in_flight.size() >= options.max_in_flight) return;
      std::optional<Message> next;
      {
        std::lock_guard lock(mu);
        if (!replies.empty()) {
          next = Message{Message::Kind::kReply, "reply", std::move(replies.front())};
          replies.pop_front();
        } else if (!retained_dirty.empty()) {
          const std::string subtopic = *retained_dirty.begin();
          next = Message{Message::Kind::kRetained, subtopic, retained[subtopic]};
          retained_dirty.erase(retained_dirty.begin());
        } else if (!events.empty()) {
          next = std::move(events.front());
          events.pop_front();
        } else if (periodic) {
          next = std::move(*periodic);
          periodic.reset();
        }
      }
      if (!next) return;
      if (!Hand(*next)) {
        // The connection is gone: back where it came from, in its place (the oldest event
        // goes if the queue filled meanwhile).
        std::lock_guard lock(mu);
        switch (next->kind) {
          case Message::Kind::kReply:
            replies.push_front(std::move(next->payload));
            TrimEventsLocked();
            break;
          case Message::Kind::kRetained:
            retained_dirty.insert(next->subtopic);
            break;
          case Message::Kind::kEvent:
            events.push_front(std::move(*next));
            TrimEventsLocked();
            break;
          case Message::Kind::kPeriodic:
            // A newer one may have come meanwhile: it wins.
            if (periodic) {
              ++stats.periodic_dropped;
            } else {
              periodic = std::move(next);
            }
            break;
        }
        return;
      }
    }
  }

  void Run() {
    for (;;) {
      {
        std::lock_guard lock(mu);
        if (stop) break;
      }
      if (!socket_open && Clock::now() >= next_attempt) TryConnect();
      Drain();

      pollfd fds[2] = {{wake_fd, POLLIN, 0}, {-1, 0, 0}};
      const int sock = socket_open ? mosquitto_socket(mosq) : -1;
      if (socket_open && sock < 0) {
        // Closed inside libmosquitto without a disconnect callback: never wait on it.
        ConnectionLost("connection closed");
        continue;
      }
      if (sock >= 0) {
        fds[1].fd = sock;
        fds[1].events = static_cast<short>(POLLIN | (mosquitto_want_write(mosq) ? POLLOUT : 0));
      }
      // At most 1 s: libmosquitto's keep-alive (loop_misc) needs a regular call.
      int timeout_ms = 1000;
      if (!socket_open) {
        const auto until =
            std::chrono::duration_cast<std::chrono::milliseconds>(next_attempt - Clock::now())
                .count();
        timeout_ms = static_cast<int>(std::clamp<int64_t>(until, 0, 1000));
      }
      const int n = ::poll(fds, sock >= 0 ? 2 : 1, timeout_ms);
      if (n < 0 && errno != EINTR) {
        spdlog::error("mqtt: poll: {}", std::strerror(errno));
      }
      if (fds[0].revents & POLLIN) {
        uint64_t count;
        [[maybe_unused]] const ssize_t r = ::read(wake_fd, &count, sizeof(count));
      }
      if (sock >= 0) {
        int rc = MOSQ_ERR_SUCCESS;
        if (fds[1].revents & (POLLIN | POLLHUP | POLLERR)) rc = mosquitto_loop_read(mosq, 16);
        if (rc == MOSQ_ERR_SUCCESS && socket_open && (fds[1].revents & POLLOUT)) {
          rc = mosquitto_loop_write(mosq, 16);
        }
        if (rc == MOSQ_ERR_SUCCESS && socket_open) rc = mosquitto_loop_misc(mosq);
        if (rc != MOSQ_ERR_SUCCESS && socket_open) {
          // libmosquitto calls on_disconnect for most of these; for the rest (a refused
          // connect seen on the socket) this is the only notice.
          ConnectionLost(rc == MOSQ_ERR_KEEPALIVE
                             ? "the broker did not answer within the keep-alive"
                             : "connection lost: " + MosquittoError(rc));
        }
      }
    }
    Shutdown();
  }

  // Offline, then disconnect, written within linger_s when the broker reads.
  void Shutdown() {
    if (!connected) return;
    int mid = 0;
    const std::string topic = Topic("availability");
    const std::string payload = AvailabilityPayload(false);
    mosquitto_publish(mosq, &mid, topic.c_str(), static_cast<int>(payload.size()), payload.data(),
                      options.qos, true);
    mosquitto_disconnect(mosq);
    const auto deadline =
        Clock::now() + std::chrono::microseconds(static_cast<int64_t>(linger_s * 1e6));
    while (mosquitto_want_write(mosq) && Clock::now() < deadline) {
      const int sock = mosquitto_socket(mosq);
      if (sock < 0) break;
      pollfd fd{sock, POLLOUT, 0};
      if (::poll(&fd, 1, 50) > 0 && mosquitto_loop_write(mosq, 16) != MOSQ_ERR_SUCCESS) break;
    }
    connected = false;
  }
};

MqttPublisher::MqttPublisher(std::shared_ptr<Impl> impl) : impl_(std::move(impl)) {}

MqttPublisher::~MqttPublisher() { Stop(); }

MqttPublisher::Impl::~Impl() {
  if (mosq != nullptr) mosquitto_destroy(mosq);
  if (wake_fd >= 0) ::close(wake_fd);
}

std::unique_ptr<MqttPublisher> MqttPublisher::Start(const MqttOptions& options, Handler handler,
                                                    std::string* error) {
  if (const auto problems = options.Validate(); !problems.empty()) {
    *error = "mqtt." + problems.front();
    return nullptr;
  }
  InitLibraryOnce();
  auto impl = std::make_shared<Impl>();
  impl->self = impl;
  impl->options = options;
  impl->handler = std::move(handler);
  impl->wake_fd = ::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
  if (impl->wake_fd < 0) {
    *error = std::string("mqtt: eventfd: ") + std::strerror(errno);
    return nullptr;
  }
  Impl* p = impl.get();
  if (const std::string why = impl->CreateHandle(); !why.empty()) {
    *error = "mqtt: " + why;
    return nullptr;
  }
  impl->thread = std::thread([p] { p->Run(); });
  return std::unique_ptr<MqttPublisher>(new MqttPublisher(std::move(impl)));
}

void MqttPublisher::Stop(double linger_s) {
  {
    std::lock_guard lock(impl_->mu);
    if (impl_->stop && !impl_->thread.joinable()) return;
    impl_->stop = true;
    impl_->linger_s = linger_s;
  }
  impl_->Wake();
  if (impl_->thread.joinable()) impl_->thread.join();
}

void MqttPublisher::SetRetained(const std::string& subtopic, std::string payload) {
  {
    std::lock_guard lock(impl_->mu);
    if (impl_->stop) return;
    impl_->retained[subtopic] = std::move(payload);
    impl_->retained_dirty.insert(subtopic);
  }
  impl_->Wake();
}

void MqttPublisher::PublishEvent(const std::string& subtopic, std::string payload) {
  {
    std::lock_guard lock(impl_->mu);
    if (impl_->stop) return;
    impl_->events.push_back(Message{Message::Kind::kEvent, subtopic, std::move(payload)});
    impl_->TrimEventsLocked();
  }
  impl_->Wake();
}

void MqttPublisher::PublishPeriodic(const std::string& subtopic, std::string payload) {
  {
    std::lock_guard lock(impl_->mu);
    if (impl_->stop) return;
    if (impl_->periodic) ++impl_->stats.periodic_dropped;
    impl_->periodic = Message{Message::Kind::kPeriodic, subtopic, std::move(payload)};
  }
  impl_->Wake();
}

MqttPublisher::Stats MqttPublisher::stats() const {
  std::lock_guard lock(impl_->mu);
  Stats s = impl_->stats;
  s.queued = impl_->events.size() + impl_->replies.size() + impl_->retained_dirty.size() +
             (impl_->periodic ? 1 : 0);
  return s;
}

const std::string& MqttPublisher::topic_prefix() const { return impl_->options.topic_prefix; }

}  // namespace calibd
