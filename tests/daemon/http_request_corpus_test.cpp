// The seed corpus of tools/fuzz/http_request_fuzz.cpp (tests/fuzz_corpus/http_request: the
// hostile cases of issue 14 and plain requests) through the same checks, in the normal suite:
// each input, sent as one client's bytes, gets nothing or an HTTP response, and the server
// answers a plain status request after each.
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include <gtest/gtest.h>

#include "daemon/http_server.h"
#include "tests/support/http_client.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;

TEST(HttpRequestCorpusTest, EverySeedGetsAnHttpAnswerOrNoneAndTheServerGoesOn) {
  HttpServerOptions o;
  o.listen = "127.0.0.1:0";
  o.token = "0123456789abcdef0123456789abcdef";
  o.connection_timeout_s = 1;
  o.page_html = "<script nonce=\"{{NONCE}}\"></script>";
  std::string error;
  auto server = HttpServer::Start(
      o,
      [](const ControlRequest& request, HttpServer::Respond respond) {
        respond(OkReply(nullptr, {{"command", ControlCommandName(request.command)}}));
      },
      &error);
  ASSERT_TRUE(server) << error;
  const fs::path dir = fs::path(CALIBD_SOURCE_DIR) / "tests/fuzz_corpus/http_request";
  int seeds = 0;
  for (const auto& entry : fs::directory_iterator(dir)) {
    std::ifstream in(entry.path(), std::ios::binary);
    std::stringstream bytes;
    bytes << in.rdbuf();
    SCOPED_TRACE(entry.path().filename().string());
    const int fd = testing::Connect(server->port());
    ASSERT_GE(fd, 0);
    testing::SendAll(fd, bytes.str());
    ::shutdown(fd, SHUT_WR);
    const std::string got = testing::ReadUntil(
        fd, [](const std::string& s) { return s.find("\r\n\r\n") != std::string::npos; }, 5s);
    ::close(fd);
    EXPECT_TRUE(got.empty() || got.rfind("HTTP/1.", 0) == 0) << got.substr(0, 80);
    EXPECT_EQ(testing::Request(server->port(), "GET", "/api/status").status, 200);
    ++seeds;
  }
  EXPECT_GE(seeds, 10);
}

}  // namespace
}  // namespace calibd
