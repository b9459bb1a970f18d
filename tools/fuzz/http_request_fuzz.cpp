// libFuzzer target for the HTTP server (daemon/http_server.h). Build with
// CXX=clang++ -DCALIBD_BUILD_FUZZ=ON and run, e.g.:
//   build-fuzz/tools/http_request_fuzz -max_total_time=300 -max_len=65536
//       -dict=tools/fuzz/http_request.dict /tmp/corpus tests/fuzz_corpus/http_request
// (one command line).
// libMicroHTTPd parses requests from sockets only, so the input is sent as it is, as one
// client's bytes, over loopback to a server in this process (instrumented, with a page and the
// live view's resource), whose handler answers every request, some at once and some later
// from another thread (as the daemon's save and cancel). The client half-closes, reads until
// the server closes or 2 s pass, and checks what it got: nothing, or a response whose status
// line is HTTP/1.x. Besides crashes and sanitizer findings it aborts when the server stops
// answering (a new client's status request must get 200 after each input).
// tests/daemon/http_server_test.cpp holds the hostile cases the seed corpus starts from.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>
#include <thread>

#include "daemon/http_server.h"

namespace calibd {
namespace fuzz {

constexpr char kToken[] = "0123456789abcdef0123456789abcdef";

HttpServer& Server() {
  static std::unique_ptr<HttpServer> server = [] {
    HttpServerOptions o;
    o.listen = "127.0.0.1:0";
    o.token = kToken;
    o.connection_timeout_s = 1;
    o.page_html = "<script nonce=\"{{NONCE}}\"></script>";
    o.resources = [](const std::string& path, HttpResource* resource) {
      if (path == "/metrics") {
        resource->content_type = "text/plain; version=0.0.4; charset=utf-8";
        resource->body = "calibd_up 1\n";
        return true;
      }
      if (path != "/api/live") return false;
      resource->body = "{\"seq\":0}";
      return true;
    };
    std::string error;
    auto s = HttpServer::Start(
        o,
        [](const ControlRequest& request, HttpServer::Respond respond) {
          if (request.command == ControlCommand::kSave) {  // answered later, elsewhere
            std::thread([respond] { respond(OkReply(nullptr)); }).detach();
          } else {
            respond(OkReply(nullptr, {{"command", ControlCommandName(request.command)}}));
          }
        },
        &error);
    if (!s) {
      std::fprintf(stderr, "http_request_fuzz: %s\n", error.c_str());
      std::abort();
    }
    return s;
  }();
  return *server;
}

int Connect(uint16_t port) {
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

// Sends `bytes`, half-closes, and reads what comes back until EOF, 100 ms without more after
// the first bytes (a kept-alive connection), or 2 s.
std::string Exchange(uint16_t port, const uint8_t* data, size_t size) {
  const int fd = Connect(port);
  if (fd < 0) std::abort();
  size_t sent = 0;
  while (sent < size) {
    const ssize_t n = ::send(fd, data + sent, size - sent, MSG_NOSIGNAL);
    if (n <= 0) break;  // the server closed early (a refusal): fine
    sent += static_cast<size_t>(n);
  }
  ::shutdown(fd, SHUT_WR);
  std::string got;
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(2);
  while (std::chrono::steady_clock::now() < end) {
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, got.empty() ? 50 : 100) <= 0) {
      if (!got.empty()) break;
      continue;
    }
    char buf[8192];
    const ssize_t n = ::recv(fd, buf, sizeof(buf), 0);
    if (n <= 0) break;
    got.append(buf, static_cast<size_t>(n));
  }
  ::close(fd);
  return got;
}

}  // namespace fuzz
}  // namespace calibd

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace calibd::fuzz;
  const uint16_t port = Server().port();
  const std::string got = Exchange(port, data, size);
  if (!got.empty() && got.rfind("HTTP/1.", 0) != 0) {
    std::fprintf(stderr, "not an HTTP response: %.80s\n", got.c_str());
    std::abort();
  }
  // The server goes on: a plain request is answered.
  static const std::string kStatus = "GET /api/status HTTP/1.1\r\nHost: x\r\n\r\n";
  const std::string status =
      Exchange(port, reinterpret_cast<const uint8_t*>(kStatus.data()), kStatus.size());
  if (status.rfind("HTTP/1.1 200", 0) != 0) {
    std::fprintf(stderr, "the server stopped answering: %.80s\n", status.c_str());
    std::abort();
  }
  return 0;
}
