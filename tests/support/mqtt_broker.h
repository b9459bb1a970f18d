// Test support for MQTT: a real Mosquitto broker (Debian's `mosquitto`) on a free loopback
// port, a subscriber that records what arrives (libmosquitto, its own thread), and a "stalled"
// broker that accepts a connection, answers CONNACK and then never reads.
#pragma once

#include <arpa/inet.h>
#include <fcntl.h>
#include <mosquitto.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <fstream>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

namespace calibd::testing {

// A loopback port nobody listens on now (bound and released: another process could take it
// before the caller does, which the broker's start then reports).
inline int FreeLoopbackPort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof(a);
  int port = -1;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) == 0 &&
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0) {
    port = ntohs(a.sin_port);
  }
  ::close(fd);
  return port;
}

// Whether something accepts TCP connections on 127.0.0.1:port.
inline bool LoopbackAccepts(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = htons(static_cast<uint16_t>(port));
  const bool ok = ::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) == 0;
  ::close(fd);
  return ok;
}

// `mosquitto -c DIR/mosquitto.conf`: listener on 127.0.0.1:port, anonymous, no persistence
// (a restarted broker has lost every retained message), its log in DIR/mosquitto.log.
class MosquittoBroker {
 public:
  MosquittoBroker(std::string dir, int port) : dir_(std::move(dir)), port_(port) {}
  ~MosquittoBroker() { Kill(); }
  MosquittoBroker(const MosquittoBroker&) = delete;
  MosquittoBroker& operator=(const MosquittoBroker&) = delete;

  int port() const { return port_; }
  // Only users of this mosquitto_passwd file, from the next Start() on.
  void RequirePasswords(std::string password_file) { password_file_ = std::move(password_file); }
  // TLS on the listener, from the next Start() on (PEM files).
  void UseTls(std::string cert_file, std::string key_file) {
    tls_cert_ = std::move(cert_file);
    tls_key_ = std::move(key_file);
  }

  // Starts it and waits until it accepts connections (up to 20 s); false with *error (its
  // log) when it exits or never listens.
  bool Start(std::string* error) {
    Kill();
    const std::string conf = dir_ + "/mosquitto.conf";
    {
      std::ofstream out(conf);
      out << "listener " << port_ << " 127.0.0.1\n"
          << (password_file_.empty()
                  ? "allow_anonymous true\n"
                  : "allow_anonymous false\npassword_file " + password_file_ + "\n")
          << (tls_cert_.empty() ? "" : "certfile " + tls_cert_ + "\nkeyfile " + tls_key_ + "\n")
          << "persistence false\n"
          << "log_dest stderr\n"
          << "log_type all\n";
      // As root the broker would switch to the `mosquitto` user; stay, to write the log here.
      if (::geteuid() == 0) out << "user root\n";
    }
    const std::string log = dir_ + "/mosquitto.log";
    pid_ = ::fork();
    if (pid_ == 0) {
      const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
      if (fd >= 0) {
        ::dup2(fd, 1);
        ::dup2(fd, 2);
      }
      ::execl("/usr/sbin/mosquitto", "mosquitto", "-c", conf.c_str(), static_cast<char*>(nullptr));
      ::_exit(127);
    }
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
    while (std::chrono::steady_clock::now() < deadline) {
      int status = 0;
      if (::waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        *error = "mosquitto exited at start; its log:\n" + ReadLog();
        return false;
      }
      if (LoopbackAccepts(port_)) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    *error =
        "mosquitto does not listen on port " + std::to_string(port_) + "; its log:\n" + ReadLog();
    Kill();
    return false;
  }

  // SIGKILL: the broker is gone at once, with every retained message.
  void Kill() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
      pid_ = -1;
    }
  }

  std::string ReadLog() const {
    std::ifstream in(dir_ + "/mosquitto.log");
    return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }

 private:
  std::string dir_;
  int port_;
  std::string password_file_;
  std::string tls_cert_, tls_key_;
  pid_t pid_ = -1;
};

struct MqttMessage {
  std::string topic;
  std::string payload;
  bool retain = false;
};

// A client subscribed to `filter` on 127.0.0.1:port that records every message, reconnecting
// (and subscribing again) when the broker comes back.
class MqttSubscriber {
 public:
  MqttSubscriber(int port, std::string filter) : filter_(std::move(filter)) {
    mosquitto_lib_init();
    const std::string id = "calibd-test-sub-" + std::to_string(::getpid()) + "-" +
                           std::to_string(reinterpret_cast<uintptr_t>(this));
    mosq_ = mosquitto_new(id.c_str(), true, this);
    mosquitto_reconnect_delay_set(mosq_, 1, 1, false);
    mosquitto_connect_callback_set(mosq_, [](mosquitto* m, void* self, int rc) {
      auto* s = static_cast<MqttSubscriber*>(self);
      if (rc == 0) mosquitto_subscribe(m, nullptr, s->filter_.c_str(), 1);
      std::lock_guard lock(s->mu_);
      s->connected_ = rc == 0;
      s->cv_.notify_all();
    });
    mosquitto_subscribe_callback_set(mosq_, [](mosquitto*, void* self, int, int, const int*) {
      auto* s = static_cast<MqttSubscriber*>(self);
      std::lock_guard lock(s->mu_);
      ++s->subscriptions_;
      s->cv_.notify_all();
    });
    mosquitto_disconnect_callback_set(mosq_, [](mosquitto*, void* self, int) {
      auto* s = static_cast<MqttSubscriber*>(self);
      std::lock_guard lock(s->mu_);
      s->connected_ = false;
    });
    mosquitto_message_callback_set(mosq_, [](mosquitto*, void* self, const mosquitto_message* m) {
      auto* s = static_cast<MqttSubscriber*>(self);
      std::lock_guard lock(s->mu_);
      s->messages_.push_back(
          {m->topic,
           std::string(static_cast<const char*>(m->payload), static_cast<size_t>(m->payloadlen)),
           m->retain});
      s->cv_.notify_all();
    });
    mosquitto_connect_async(mosq_, "127.0.0.1", port, 10);
    mosquitto_loop_start(mosq_);
  }
  ~MqttSubscriber() {
    mosquitto_disconnect(mosq_);
    mosquitto_loop_stop(mosq_, true);
    mosquitto_destroy(mosq_);
  }
  MqttSubscriber(const MqttSubscriber&) = delete;
  MqttSubscriber& operator=(const MqttSubscriber&) = delete;

  // Until `n` subscriptions were acknowledged (one per connection), up to `timeout`.
  bool WaitSubscribed(int n, std::chrono::milliseconds timeout) {
    std::unique_lock lock(mu_);
    return cv_.wait_for(lock, timeout, [&] { return subscriptions_ >= n; });
  }

  // The first message (from index `from` on) that `pred` accepts, waiting up to `timeout`.
  std::optional<MqttMessage> WaitFor(const std::function<bool(const MqttMessage&)>& pred,
                                     std::chrono::milliseconds timeout, size_t from = 0) {
    std::unique_lock lock(mu_);
    std::optional<MqttMessage> found;
    cv_.wait_for(lock, timeout, [&] {
      for (size_t i = from; i < messages_.size(); ++i) {
        if (pred(messages_[i])) {
          found = messages_[i];
          return true;
        }
      }
      return false;
    });
    return found;
  }
  std::optional<MqttMessage> WaitForTopic(const std::string& topic,
                                          std::chrono::milliseconds timeout, size_t from = 0) {
    return WaitFor([&](const MqttMessage& m) { return m.topic == topic; }, timeout, from);
  }

  std::vector<MqttMessage> Messages() const {
    std::lock_guard lock(mu_);
    return messages_;
  }
  size_t Count() const {
    std::lock_guard lock(mu_);
    return messages_.size();
  }

  bool Publish(const std::string& topic, const std::string& payload) {
    return mosquitto_publish(mosq_, nullptr, topic.c_str(), static_cast<int>(payload.size()),
                             payload.data(), 1, false) == MOSQ_ERR_SUCCESS;
  }

 private:
  std::string filter_;
  mosquitto* mosq_ = nullptr;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  bool connected_ = false;
  int subscriptions_ = 0;
  std::vector<MqttMessage> messages_;
};

// A broker that accepts every connection, reads the client's first packet, answers CONNACK
// (accepted) and then never reads again: the client's writes pile up in a small receive
// buffer until they block.
class StalledBroker {
 public:
  StalledBroker() {
    fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    const int small = 4096;
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVBUF, &small, sizeof(small));
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t len = sizeof(a);
    ::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof(a));
    ::listen(fd_, 16);
    ::getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &len);
    port_ = ntohs(a.sin_port);
    thread_ = std::thread([this] {
      while (!stop_) {
        const int c = ::accept4(fd_, nullptr, nullptr, SOCK_CLOEXEC);
        if (c < 0) continue;
        char buf[1024];
        if (::recv(c, buf, sizeof(buf), 0) > 0) {
          const unsigned char connack[] = {0x20, 0x02, 0x00, 0x00};
          ::send(c, connack, sizeof(connack), MSG_NOSIGNAL);
        }
        std::lock_guard lock(mu_);
        clients_.push_back(c);  // held open, never read
      }
    });
  }
  ~StalledBroker() {
    stop_ = true;
    ::shutdown(fd_, SHUT_RDWR);
    // accept() does not return on shutdown of a listening socket everywhere: connect once.
    LoopbackAccepts(port_);
    thread_.join();
    ::close(fd_);
    for (int c : clients_) ::close(c);
  }
  StalledBroker(const StalledBroker&) = delete;
  StalledBroker& operator=(const StalledBroker&) = delete;

  int port() const { return port_; }
  size_t connections() const {
    std::lock_guard lock(mu_);
    return clients_.size();
  }

 private:
  int fd_ = -1;
  int port_ = 0;
  std::atomic<bool> stop_{false};
  std::thread thread_;
  mutable std::mutex mu_;
  std::vector<int> clients_;
};

}  // namespace calibd::testing
