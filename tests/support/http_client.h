// A minimal HTTP/1.1 client over raw loopback sockets, for tests that must send what no real
// client would (a 10 MB header, garbage, an unfinished request) as well as plain requests.
#pragma once

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <functional>
#include <string>

namespace calibd::testing {

using namespace std::chrono_literals;

inline int Connect(uint16_t port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(port);
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

inline bool SendAll(int fd, const std::string& bytes) {
  size_t sent = 0;
  while (sent < bytes.size()) {
    const ssize_t n = ::send(fd, bytes.data() + sent, bytes.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) return false;
    sent += static_cast<size_t>(n);
  }
  return true;
}

// Reads until `done(received)` or EOF or the deadline (a hang guard, never a measurement).
inline std::string ReadUntil(int fd, const std::function<bool(const std::string&)>& done,
                             std::chrono::milliseconds deadline = 30s, bool* eof = nullptr) {
  std::string got;
  const auto end = std::chrono::steady_clock::now() + deadline;
  if (eof) *eof = false;
  while (!done(got) && std::chrono::steady_clock::now() < end) {
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, 100) <= 0) continue;
    char buf[8192];
    const ssize_t n = ::recv(fd, buf, sizeof(buf), 0);
    if (n <= 0) {
      if (eof) *eof = true;
      break;
    }
    got.append(buf, static_cast<size_t>(n));
  }
  return got;
}

struct Response {
  int status = 0;
  std::string headers;
  std::string body;
};

// One request on a new connection ("Connection: close"), the whole response.
inline Response Request(uint16_t port, const std::string& method, const std::string& path,
                        const std::string& body = "", const std::string& extra_headers = "") {
  Response r;
  const int fd = Connect(port);
  if (fd < 0) return r;
  std::string req =
      method + " " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n" + extra_headers;
  if (!body.empty() || method == "POST") {
    req +=
        "Content-Type: application/json\r\nContent-Length: " + std::to_string(body.size()) + "\r\n";
  }
  req += "\r\n" + body;
  SendAll(fd, req);
  bool eof = false;
  const std::string got = ReadUntil(
      fd, [](const std::string&) { return false; }, 30s, &eof);
  ::close(fd);
  const size_t split = got.find("\r\n\r\n");
  if (got.rfind("HTTP/1.", 0) != 0 || split == std::string::npos) return r;
  r.status = std::stoi(got.substr(9, 3));
  r.headers = got.substr(0, split);
  r.body = got.substr(split + 4);
  return r;
}

// Raises this process's soft limit on descriptors to 4096, or as far as the hard limit
// allows (1024 is a common default): for tests that open 1000 client sockets.
inline void RaiseDescriptorLimit() {
  rlimit limit{};
  if (::getrlimit(RLIMIT_NOFILE, &limit) == 0 && limit.rlim_cur < 4096) {
    limit.rlim_cur = std::min<rlim_t>(4096, limit.rlim_max);
    ::setrlimit(RLIMIT_NOFILE, &limit);
  }
}

}  // namespace calibd::testing
