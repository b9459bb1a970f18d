// The MQTT client: the daemon's telemetry to the site's broker (libmosquitto), on a thread of
// its own that nothing else ever waits for.
//
// What it keeps, and what it drops when the broker is away or slow:
//   - retained topics (state, active, verification, availability): the latest payload of each,
//     never dropped; published when set and again after every (re)connect, so a broker that
//     restarted without persistence has them back;
//   - events (event/drift, event/result, event/activation): queued in order, published once;
//     only when max_queued_events are waiting is the oldest dropped (counted in
//     events_dropped): a broker away for hours, with an event every few seconds;
//   - periodic messages (status): stale ones are worthless, so one that cannot be handed over
//     now (no connection, or max_in_flight messages not yet written) replaces the one waiting
//     and the replaced one is counted in periodic_dropped.
// Messages handed to libmosquitto and not yet written to the socket (QoS 0) or acknowledged
// (QoS 1, 2) are bounded by max_in_flight, so a broker that accepts the connection and never
// reads holds at most that many; libmosquitto's keep-alive then drops the connection and the
// client reconnects.
//
// Connection: started without waiting for the broker (Start() returns at once even when it is
// down); connects and reconnects with exponential backoff (reconnect_initial_s doubling to
// reconnect_max_s). The last will marks `<prefix>/availability` offline, retained, so a daemon
// that is killed shows as offline once the broker notices (at once when the kernel closes the
// socket; at most 1.5 keep-alives when the host is gone). Stop() publishes offline itself.
//
// Commands (options.commands): messages on `<prefix>/cmd` are parsed as control requests (the
// socket's line format and limits) and given to the handler; its reply goes to
// `<prefix>/reply`. A message that is not a valid request gets the socket's error reply.
//
// Threads: every public method may be called from any thread and only takes a leaf lock and
// wakes the client's thread; the handler is called on the client's thread and must not block
// (as the control socket's: the service answers later from its request thread).
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "protocol/control_protocol.h"

namespace calibd {

struct MqttOptions {
  std::string host;
  int port = 1883;
  std::string client_id;
  std::string topic_prefix;  // every topic is "<topic_prefix>/<subtopic>"
  std::string instance;      // named in the availability payloads
  std::string username;      // empty: none
  std::string password;
  std::string tls_ca_file;  // empty: no TLS
  std::string tls_cert_file;
  std::string tls_key_file;
  int keepalive_s = 30;
  int qos = 1;
  bool commands = false;
  // Bounds (see the file comment).
  size_t max_in_flight = 32;
  size_t max_queued_events = 1000;
  double reconnect_initial_s = 0.5;
  double reconnect_max_s = 10.0;

  std::vector<std::string> Validate() const;
};

class MqttPublisher {
 public:
  // Answers one request through `reply`, now or later, from any thread (once).
  using Reply = std::function<void(nlohmann::json reply)>;
  using Handler = std::function<void(const ControlRequest& request, Reply reply)>;

  struct Stats {
    bool connected = false;
    uint64_t connects = 0;          // successful connections (the first included)
    uint64_t published = 0;         // messages handed to the broker's connection
    uint64_t periodic_dropped = 0;  // periodic messages replaced before they could be sent
    uint64_t events_dropped = 0;    // events (or command replies) dropped: max_queued_events
                                    // of them were waiting
    uint64_t queued = 0;            // events, replies and retained messages waiting
    uint64_t in_flight = 0;         // handed over, not yet written (QoS 0) or acknowledged
    uint64_t commands = 0;          // command messages received
    std::string last_error;         // why the last connection failed or ended ("" none yet)
  };

  // Checks the options and starts the client's thread; nullptr with *error naming the option
  // when they are invalid. Never waits for the broker.
  static std::unique_ptr<MqttPublisher> Start(const MqttOptions& options, Handler handler,
                                              std::string* error);
  ~MqttPublisher();  // Stop()
  MqttPublisher(const MqttPublisher&) = delete;
  MqttPublisher& operator=(const MqttPublisher&) = delete;

  // Publishes availability offline and disconnects, when connected, waiting at most
  // `linger_s` for that to be written; then stops the thread. Idempotent.
  void Stop(double linger_s = 1.0);

  // `<prefix>/<subtopic>`, retained; replaces what was set before under that subtopic.
  void SetRetained(const std::string& subtopic, std::string payload);
  // `<prefix>/<subtopic>`, not retained, queued in order.
  void PublishEvent(const std::string& subtopic, std::string payload);
  // `<prefix>/<subtopic>`, not retained; replaces the one waiting.
  void PublishPeriodic(const std::string& subtopic, std::string payload);

  Stats stats() const;
  const std::string& topic_prefix() const;

 private:
  struct Impl;
  explicit MqttPublisher(std::shared_ptr<Impl> impl);
  std::shared_ptr<Impl> impl_;  // shared with the replies the service has yet to give
};

}  // namespace calibd
