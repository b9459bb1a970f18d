// The HTTP server (daemon/http_server.h) against a handler of the test's own, over raw
// loopback sockets: the interface contract (paths, methods, token, bodies, replies), deferred
// replies, the event stream, and hostile clients (a 10 MB header, garbage, 1000 connections,
// a slowloris client, a stop with parked connections).
#include "daemon/http_server.h"

#include <unistd.h>

#include <atomic>
#include <chrono>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/support/http_client.h"

namespace calibd {
namespace {

using nlohmann::json;
using ::testing::HasSubstr;
using namespace std::chrono_literals;

constexpr const char kToken[] = "0123456789abcdef0123456789abcdef";

using testing::Connect;
using testing::ReadUntil;
using testing::Request;
using testing::Response;
using testing::SendAll;

std::string Auth() { return std::string("Authorization: Bearer ") + kToken + "\r\n"; }

// A handler that answers at once with the command's name, or parks the reply (Park()).
class Fixture : public ::testing::Test {
 protected:
  void SetUp() override { StartServer(); }
  void StartServer(HttpServerOptions o = {}) {
    o.listen = "127.0.0.1:0";
    o.token = kToken;
    std::string error;
    server_ = HttpServer::Start(
        o,
        [this](const ControlRequest& request, HttpServer::Respond respond) {
          std::lock_guard<std::mutex> lock(mu_);
          requests_.push_back(request);
          if (park_) {
            parked_ = std::move(respond);
            return;
          }
          respond(OkReply(nullptr, {{"command", ControlCommandName(request.command)},
                                    {"force", request.force}}));
        },
        &error);
    ASSERT_TRUE(server_) << error;
  }
  std::vector<ControlRequest> Requests() {
    std::lock_guard<std::mutex> lock(mu_);
    return requests_;
  }
  std::mutex mu_;
  std::vector<ControlRequest> requests_;
  bool park_ = false;
  HttpServer::Respond parked_;
  std::unique_ptr<HttpServer> server_;
};

using HttpServerTest = Fixture;

TEST(HttpListenAddressTest, NumericAddressesAndPortsOnly) {
  HttpListenAddress a;
  std::string error;
  ASSERT_TRUE(ParseHttpListenAddress("127.0.0.1:8090", &a, &error)) << error;
  EXPECT_EQ(a.host, "127.0.0.1");
  EXPECT_EQ(a.port, 8090);
  EXPECT_TRUE(a.loopback);
  ASSERT_TRUE(ParseHttpListenAddress("[::1]:80", &a, &error)) << error;
  EXPECT_TRUE(a.ipv6);
  EXPECT_TRUE(a.loopback);
  ASSERT_TRUE(ParseHttpListenAddress("0.0.0.0:8090", &a, &error));
  EXPECT_FALSE(a.loopback);
  EXPECT_FALSE(ParseHttpListenAddress("localhost:8090", &a, &error));
  EXPECT_THAT(error, HasSubstr("not an IPv4 address"));
  EXPECT_FALSE(ParseHttpListenAddress("127.0.0.1:65536", &a, &error));
  EXPECT_THAT(error, HasSubstr("[0, 65535]"));
  EXPECT_FALSE(ParseHttpListenAddress("127.0.0.1", &a, &error));
  EXPECT_FALSE(ParseHttpListenAddress("[::1]8090", &a, &error));
  EXPECT_FALSE(ParseHttpListenAddress("::1:8090", &a, &error));

  HttpServerOptions o;
  o.token = "short";
  o.max_connections = 0;
  o.connection_timeout_s = 0;
  const auto problems = o.Validate();
  ASSERT_EQ(problems.size(), 3u);
  EXPECT_THAT(problems[0], HasSubstr("at least 16 characters"));
  EXPECT_EQ(problems[1], "http.max_connections = 0: must be >= 1");
  EXPECT_EQ(problems[2], "http.connection_timeout_s = 0: must be in [1, 3600]");
}

TEST_F(HttpServerTest, ReadCommandsAreOpenAndAnsweredAsOnTheSocket) {
  const Response r = Request(server_->port(), "GET", "/api/status");
  ASSERT_EQ(r.status, 200) << r.headers;
  EXPECT_THAT(r.headers, HasSubstr("Content-Type: application/json"));
  EXPECT_THAT(r.headers, HasSubstr("Content-Security-Policy: default-src 'none'"));
  const json reply = json::parse(r.body);
  EXPECT_EQ(reply["ok"], true);
  EXPECT_EQ(reply["id"], nullptr);
  EXPECT_EQ(reply["command"], "status");
  EXPECT_EQ(Request(server_->port(), "GET", "/api/get_active").status, 200);
  ASSERT_EQ(Requests().size(), 2u);
  EXPECT_EQ(Requests()[1].command, ControlCommand::kGetActive);
}

TEST_F(HttpServerTest, AnActionNeedsTheTokenAndNothingHappensWithoutIt) {
  Response r = Request(server_->port(), "POST", "/api/start_capture");
  EXPECT_EQ(r.status, 403);
  EXPECT_EQ(json::parse(r.body)["error"]["code"], "permission_denied");
  EXPECT_THAT(r.body, HasSubstr("needs the token"));
  r = Request(server_->port(), "POST", "/api/start_capture", "",
              "Authorization: Bearer 0123456789abcdef0123456789abcdeX\r\n");
  EXPECT_EQ(r.status, 403);
  EXPECT_THAT(r.body, HasSubstr("wrong token"));
  r = Request(server_->port(), "POST", "/api/start_capture", "", "Authorization: Bearer\r\n");
  EXPECT_EQ(r.status, 403);
  EXPECT_TRUE(Requests().empty()) << "a refused action reached the handler";
  EXPECT_EQ(server_->stats().actions_refused, 3u);

  r = Request(server_->port(), "POST", "/api/start_capture", "", Auth());
  EXPECT_EQ(r.status, 200) << r.body;
  r = Request(server_->port(), "POST", "/api/save", R"({"force": true})", Auth());
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(json::parse(r.body)["force"], true);
  ASSERT_EQ(Requests().size(), 2u);
  EXPECT_EQ(Requests()[0].command, ControlCommand::kStartCapture);
  EXPECT_TRUE(Requests()[1].force);
}

TEST_F(HttpServerTest, WrongPathsMethodsAndBodiesAreRefusedNamingWhy) {
  const uint16_t port = server_->port();
  Response r = Request(port, "GET", "/etc/passwd");
  EXPECT_EQ(r.status, 404);
  EXPECT_THAT(r.body, HasSubstr("no such path"));
  r = Request(port, "GET", "/api/../../etc/passwd");
  EXPECT_EQ(r.status, 404);
  r = Request(port, "GET", "/api/frobnicate");
  EXPECT_EQ(r.status, 404);
  EXPECT_THAT(r.body, HasSubstr("no such command: 'frobnicate'"));
  EXPECT_EQ(Request(port, "GET", "/api/subscribe").status, 404) << "events are /api/events";
  r = Request(port, "GET", "/api/save");
  EXPECT_EQ(r.status, 405);
  EXPECT_THAT(r.headers, HasSubstr("Allow: POST"));
  r = Request(port, "POST", "/api/status", "", Auth());
  EXPECT_EQ(r.status, 405);
  EXPECT_THAT(r.headers, HasSubstr("Allow: GET"));
  r = Request(port, "POST", "/api/save", "[1, 2]", Auth());
  EXPECT_EQ(r.status, 400);
  EXPECT_THAT(r.body, HasSubstr("JSON object"));
  r = Request(port, "POST", "/api/save", "{not json", Auth());
  EXPECT_EQ(r.status, 400);
  r = Request(port, "POST", "/api/save", R"({"force": "yes"})", Auth());
  EXPECT_EQ(r.status, 400);
  EXPECT_EQ(json::parse(r.body)["error"]["code"], "bad_argument");
  r = Request(port, "POST", "/api/save", R"({"cmd": "reset"})", Auth());
  EXPECT_EQ(r.status, 400);
  EXPECT_THAT(r.body, HasSubstr("the command is the path"));
  r = Request(port, "POST", "/api/save", "{\"force\": \"" + std::string(20000, 'x') + "\"}",
              Auth());
  EXPECT_EQ(r.status, 413);
  EXPECT_THAT(r.body, HasSubstr("http.max_body_bytes = 16384"));
  EXPECT_TRUE(Requests().empty());
}

TEST_F(HttpServerTest, ADeferredReplyParksItsConnectionAndOthersAreServedMeanwhile) {
  park_ = true;
  std::optional<Response> saved;
  std::thread client([&] { saved = Request(server_->port(), "POST", "/api/save", "", Auth()); });
  // Wait (bounded) until the handler has the request, then serve another client.
  for (int i = 0; i < 3000 && Requests().empty(); ++i) std::this_thread::sleep_for(10ms);
  ASSERT_EQ(Requests().size(), 1u);
  {
    std::lock_guard<std::mutex> lock(mu_);
    park_ = false;
  }
  EXPECT_EQ(Request(server_->port(), "GET", "/api/status").status, 200);
  HttpServer::Respond respond;
  {
    std::lock_guard<std::mutex> lock(mu_);
    respond = parked_;
  }
  std::thread([respond] { respond(OkReply(nullptr, {{"saved", true}})); }).join();
  client.join();
  ASSERT_TRUE(saved);
  EXPECT_EQ(saved->status, 200);
  EXPECT_EQ(json::parse(saved->body)["saved"], true);
}

TEST_F(HttpServerTest, EventsArriveAsServerSentEvents) {
  const int fd = Connect(server_->port());
  ASSERT_GE(fd, 0);
  ASSERT_TRUE(SendAll(fd, "GET /api/events HTTP/1.1\r\nHost: x\r\n\r\n"));
  std::string got = ReadUntil(fd, [](const std::string& s) { return s.find("retry:") != s.npos; });
  EXPECT_THAT(got, HasSubstr("Content-Type: text/event-stream"));
  // Published until it arrives: the stream may be set up after a first Publish.
  for (int i = 0; i < 300 && got.find("event: state") == std::string::npos; ++i) {
    server_->Publish("state", {{"state", "capturing"}});
    got += ReadUntil(
        fd, [](const std::string& s) { return s.find("event: state") != s.npos; }, 100ms);
  }
  EXPECT_THAT(got,
              HasSubstr("event: state\ndata: {\"event\":\"state\",\"state\":\"capturing\"}\n\n"));
  EXPECT_EQ(server_->stats().subscribers_now, 1u);
  ::close(fd);
}

TEST_F(HttpServerTest, StopEndsStreamsAndAnswersParkedRequests) {
  park_ = true;
  std::optional<Response> parked;
  std::thread client([&] { parked = Request(server_->port(), "POST", "/api/cancel", "", Auth()); });
  for (int i = 0; i < 3000 && Requests().empty(); ++i) std::this_thread::sleep_for(10ms);
  ASSERT_EQ(Requests().size(), 1u);
  const int fd = Connect(server_->port());
  ASSERT_GE(fd, 0);
  ASSERT_TRUE(SendAll(fd, "GET /api/events HTTP/1.1\r\nHost: x\r\n\r\n"));
  ReadUntil(fd, [](const std::string& s) { return s.find("retry:") != s.npos; });
  server_->Stop();
  client.join();
  ASSERT_TRUE(parked);
  EXPECT_EQ(parked->status, 503);
  bool eof = false;
  ReadUntil(
      fd, [](const std::string&) { return false; }, 30s, &eof);
  EXPECT_TRUE(eof);
  ::close(fd);
  // A reply after the stop goes nowhere, and does not crash.
  HttpServer::Respond respond;
  {
    std::lock_guard<std::mutex> lock(mu_);
    respond = parked_;
  }
  respond(OkReply(nullptr));
}

TEST_F(HttpServerTest, ThePageGetsAFreshNonceAndAPolicyThatAllowsOnlyIt) {
  EXPECT_EQ(Request(server_->port(), "GET", "/").status, 404) << "no page configured";
  server_.reset();
  HttpServerOptions o;
  o.page_html = "<script nonce=\"{{NONCE}}\">1</script><style nonce=\"{{NONCE}}\"></style>";
  StartServer(o);
  const Response a = Request(server_->port(), "GET", "/");
  const Response b = Request(server_->port(), "GET", "/");
  ASSERT_EQ(a.status, 200);
  EXPECT_THAT(a.headers, HasSubstr("Content-Type: text/html; charset=utf-8"));
  const size_t at = a.headers.find("script-src 'nonce-");
  ASSERT_NE(at, std::string::npos) << a.headers;
  const std::string nonce = a.headers.substr(at + 18, 32);
  EXPECT_EQ(a.body,
            "<script nonce=\"" + nonce + "\">1</script><style nonce=\"" + nonce + "\"></style>");
  EXPECT_THAT(a.headers, HasSubstr("style-src 'nonce-" + nonce + "'"));
  EXPECT_THAT(a.headers, HasSubstr("frame-ancestors 'none'"));
  EXPECT_NE(a.body, b.body) << "the nonce is drawn per response";
  EXPECT_EQ(Request(server_->port(), "POST", "/", "", Auth()).status, 405);
}

// Resources (the live view, the metrics) are served with the type they name, inside the API
// or outside it, to GET only and without the token; a path they decline is the server's.
TEST_F(HttpServerTest, AResourceIsServedWithItsContentType) {
  EXPECT_EQ(Request(server_->port(), "GET", "/metrics").status, 404) << "no resources configured";
  server_.reset();
  HttpServerOptions o;
  std::vector<std::string> asked;
  o.resources = [&asked](const std::string& path, HttpResource* resource) {
    asked.push_back(path);
    if (path == "/metrics") {
      resource->content_type = "text/plain; version=0.0.4; charset=utf-8";
      resource->body = "calibd_up 1\n";
      return true;
    }
    if (path != "/api/live") return false;
    resource->body = "{\"seq\":3}";
    return true;
  };
  StartServer(o);
  const uint16_t port = server_->port();
  Response r = Request(port, "GET", "/metrics?ignored=1");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_THAT(r.headers, HasSubstr("Content-Type: text/plain; version=0.0.4; charset=utf-8"));
  EXPECT_EQ(r.body, "calibd_up 1\n");
  r = Request(port, "GET", "/api/live");
  ASSERT_EQ(r.status, 200) << r.body;
  EXPECT_THAT(r.headers, HasSubstr("Content-Type: application/json"));
  EXPECT_EQ(r.body, "{\"seq\":3}");
  // Declined: the API's own paths go on as before.
  r = Request(port, "GET", "/api/status");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(json::parse(r.body)["command"], "status");
  EXPECT_EQ(Request(port, "GET", "/nothing").status, 404);
  EXPECT_EQ(Request(port, "POST", "/metrics", "", Auth()).status, 404) << "GET only";
  server_.reset();  // the callback's last call is over
  EXPECT_EQ(asked, (std::vector<std::string>{"/metrics", "/api/live", "/api/status", "/nothing"}));
}

TEST_F(HttpServerTest, HostileClientsAreRefusedAndTheServerGoesOn) {
  const uint16_t port = server_->port();
  // A 10 MB header.
  {
    const int fd = Connect(port);
    ASSERT_GE(fd, 0);
    SendAll(fd, "GET /api/status HTTP/1.1\r\nHost: x\r\nX-Big: ");
    const std::string chunk(1 << 16, 'a');
    for (int i = 0; i < 160; ++i) {
      if (!SendAll(fd, chunk)) break;  // the server may close before it is all sent
    }
    bool eof = false;
    const std::string got = ReadUntil(
        fd, [](const std::string&) { return false; }, 30s, &eof);
    // libmicrohttpd answers once the connection's memory (connection_memory_bytes) is full.
    EXPECT_EQ(got.rfind("HTTP/1.1 431 Request Header Fields Too Large", 0), 0u)
        << got.substr(0, 200);
    EXPECT_TRUE(eof);
    ::close(fd);
  }
  // A request line of garbage.
  {
    const int fd = Connect(port);
    ASSERT_GE(fd, 0);
    SendAll(fd, "\x16\x03\x01 garbage garbage garbage\r\n\r\n");
    const std::string got = ReadUntil(fd, [](const std::string&) { return false; });
    EXPECT_EQ(got.rfind("HTTP/1.1 400", 0), 0u) << got.substr(0, 200);
    ::close(fd);
  }
  EXPECT_EQ(Request(port, "GET", "/api/status").status, 200);
  EXPECT_EQ(Requests().size(), 1u);
}

TEST_F(HttpServerTest, AThousandConnectionsAndASlowlorisClientDoNotLockItUp) {
  server_.reset();
  HttpServerOptions o;
  o.connection_timeout_s = 1;
  StartServer(o);
  const uint16_t port = server_->port();
  // A slowloris client: an unfinished request, then nothing.
  const int slow = Connect(port);
  ASSERT_GE(slow, 0);
  SendAll(slow, "GET /api/status HTTP/1.1\r\nHost: x\r\n");
  testing::RaiseDescriptorLimit();  // 1000 client sockets in this process
  std::vector<int> fds;
  for (int i = 0; i < 1000; ++i) {
    const int fd = Connect(port);
    if (fd >= 0) fds.push_back(fd);
  }
  EXPECT_EQ(fds.size(), 1000u) << "connect() failed: the server refuses by closing, not by "
                                  "failing the connect";
  // The slowloris connection is closed by the server (after connection_timeout_s).
  bool eof = false;
  ReadUntil(
      slow, [](const std::string&) { return false; }, 60s, &eof);
  EXPECT_TRUE(eof) << "the stalled connection was not closed";
  ::close(slow);
  // The idle connections are closed too, and a new client is served (bounded retries).
  int status = 0;
  for (int i = 0; i < 600 && status != 200; ++i) {
    status = Request(port, "GET", "/api/status").status;
    if (status != 200) std::this_thread::sleep_for(100ms);
  }
  EXPECT_EQ(status, 200);
  for (int fd : fds) ::close(fd);
  EXPECT_EQ(Request(port, "GET", "/api/status").status, 200);
}

}  // namespace
}  // namespace calibd
