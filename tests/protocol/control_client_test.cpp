// ControlClient against a scripted fake server inside the test (a Unix socket that greets and
// answers as each test says), so every path of the client runs without a daemon: the greeting
// check, id matching, events queued between replies, replies split across writes, timeouts and
// a server that goes away.
#include "protocol/control_client.h"

#include <grp.h>
#include <poll.h>
#include <stdlib.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <functional>
#include <mutex>
#include <thread>

#include <gtest/gtest.h>

#include "daemon/control_server.h"
#include "protocol/control_protocol.h"

namespace calibd {
namespace {

using json = nlohmann::json;
using namespace std::chrono_literals;

// A fresh directory for sockets, removed with its contents.
class TempDir {
 public:
  TempDir() {
    char pattern[] = "/tmp/calibd_client_XXXXXX";
    path_ = ::mkdtemp(pattern);
  }
  ~TempDir() { std::filesystem::remove_all(path_); }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

// The server side of one connection, handed to a test's handler.
class Peer {
 public:
  explicit Peer(int fd) : fd_(fd) {}
  // Writes every byte (blocking).
  void Send(const std::string& bytes) {
    size_t done = 0;
    while (fd_ >= 0 && done < bytes.size()) {
      const ssize_t n = ::send(fd_, bytes.data() + done, bytes.size() - done, MSG_NOSIGNAL);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) return;
      done += static_cast<size_t>(n);
    }
  }
  void SendJson(const json& message) { Send(ToControlLine(message)); }
  void Close() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
  }
  bool closed() const { return fd_ < 0; }
  int fd() const { return fd_; }

 private:
  int fd_;
};

// Accepts connections one at a time on `dir`/ctl.sock; greets each with `greeting` (nothing
// when empty) and calls `handler` for every request line, until destroyed.
class FakeServer {
 public:
  using Handler = std::function<void(const json& request, Peer* peer)>;

  FakeServer(const std::string& dir, Handler handler,
             std::string greeting = ToControlLine(GreetingMessage("test")))
      : path_(dir + "/ctl.sock"), handler_(std::move(handler)), greeting_(std::move(greeting)) {
    listen_fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    std::strncpy(address.sun_path, path_.c_str(), sizeof(address.sun_path) - 1);
    if (::bind(listen_fd_, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0 ||
        ::listen(listen_fd_, 8) != 0) {
      ADD_FAILURE() << "cannot listen on " << path_ << ": " << std::strerror(errno);
    }
    thread_ = std::thread([this] { Serve(); });
  }
  ~FakeServer() {
    stop_ = true;
    thread_.join();
    ::close(listen_fd_);
  }
  const std::string& path() const { return path_; }
  // Requests received so far, in order.
  std::vector<json> requests() {
    std::lock_guard<std::mutex> lock(mutex_);
    return requests_;
  }

 private:
  void Serve() {
    while (!stop_) {
      pollfd p{listen_fd_, POLLIN, 0};
      if (::poll(&p, 1, 20) <= 0) continue;
      const int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_CLOEXEC);
      if (fd < 0) continue;
      Peer peer(fd);
      if (!greeting_.empty()) peer.Send(greeting_);
      LineReader reader;
      while (!stop_ && !peer.closed()) {
        pollfd c{peer.fd(), POLLIN, 0};
        if (::poll(&c, 1, 20) <= 0) continue;
        char buffer[4096];
        const ssize_t n = ::recv(peer.fd(), buffer, sizeof(buffer), 0);
        if (n <= 0) break;
        reader.Append(std::string_view(buffer, static_cast<size_t>(n)));
        LineReader::Item item;
        while (!peer.closed() && reader.Next(&item)) {
          const json request = json::parse(item.line, nullptr, false);
          {
            std::lock_guard<std::mutex> lock(mutex_);
            requests_.push_back(request);
          }
          handler_(request, &peer);
        }
      }
      peer.Close();
    }
  }

  std::string path_;
  Handler handler_;
  std::string greeting_;
  int listen_fd_ = -1;
  std::atomic<bool> stop_{false};
  std::thread thread_;
  std::mutex mutex_;
  std::vector<json> requests_;
};

// Replies {"id": <echoed>, "ok": true, "cmd": <cmd>} to everything.
void Echo(const json& request, Peer* peer) {
  peer->SendJson(OkReply(request["id"], {{"cmd", request["cmd"]}}));
}

TEST(ControlClientTest, ConnectReadsAndKeepsTheGreeting) {
  TempDir dir;
  FakeServer server(dir.path(), Echo);
  std::string error;
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  EXPECT_EQ(error, "");
  EXPECT_EQ(client->greeting()["daemon_version"], "test");
  EXPECT_EQ(client->greeting()["protocol_version"], kControlProtocolVersion);
  EXPECT_EQ(client->socket_path(), server.path());
  EXPECT_TRUE(client->connected());
}

TEST(ControlClientTest, WrongProtocolVersionIsRefusedNamingBothVersions) {
  TempDir dir;
  json greeting = GreetingMessage("9.0.0");
  greeting["protocol_version"] = kControlProtocolVersion + 1;
  FakeServer server(dir.path(), Echo, ToControlLine(greeting));
  std::string error;
  EXPECT_EQ(ControlClient::Connect(server.path(), 2s, &error), nullptr);
  EXPECT_NE(error.find(server.path()), std::string::npos) << error;
  EXPECT_NE(error.find("version " + std::to_string(kControlProtocolVersion + 1)), std::string::npos)
      << error;
  EXPECT_NE(error.find("version " + std::to_string(kControlProtocolVersion)), std::string::npos)
      << error;
}

TEST(ControlClientTest, ServerThatIsNotCalibdIsRefused) {
  TempDir dir;
  FakeServer server(dir.path(), Echo, "{\"event\":\"hello\",\"protocol\":\"other\"}\n");
  std::string error;
  EXPECT_EQ(ControlClient::Connect(server.path(), 2s, &error), nullptr);
  EXPECT_NE(error.find("not a calibd control socket"), std::string::npos) << error;

  TempDir dir2;
  FakeServer garbage(dir2.path(), Echo, "SSH-2.0-OpenSSH\n");
  EXPECT_EQ(ControlClient::Connect(garbage.path(), 2s, &error), nullptr);
  EXPECT_NE(error.find("not a JSON object"), std::string::npos) << error;

  TempDir dir3;
  json no_version = GreetingMessage("x");
  no_version.erase("protocol_version");
  FakeServer versionless(dir3.path(), Echo, ToControlLine(no_version));
  EXPECT_EQ(ControlClient::Connect(versionless.path(), 2s, &error), nullptr);
  EXPECT_NE(error.find("no integer protocol_version"), std::string::npos) << error;
}

TEST(ControlClientTest, RefusalInsteadOfAGreetingIsReported) {
  TempDir dir;
  FakeServer server(dir.path(), Echo,
                    ToControlLine(ErrorReply(
                        nullptr, {ControlErrorCode::kInternal, "too many control clients"})));
  std::string error;
  EXPECT_EQ(ControlClient::Connect(server.path(), 2s, &error), nullptr);
  EXPECT_EQ(error, "the daemon at " + server.path() +
                       " refused the connection: internal: too many control clients");
}

TEST(ControlClientTest, SilentServerTimesOutWaitingForTheGreeting) {
  TempDir dir;
  FakeServer server(dir.path(), Echo, /*greeting=*/"");
  std::string error;
  EXPECT_EQ(ControlClient::Connect(server.path(), 100ms, &error), nullptr);
  EXPECT_NE(error.find("no greeting from " + server.path()), std::string::npos) << error;
}

TEST(ControlClientTest, MissingSocketSaysSoWithThePath) {
  TempDir dir;
  const std::string path = dir.path() + "/nothing.sock";
  std::string error;
  EXPECT_EQ(ControlClient::Connect(path, 1s, &error), nullptr);
  EXPECT_EQ(error, "no daemon socket at " + path + " (is calibd running?)");
}

TEST(ControlClientTest, SocketNobodyListensOnIsConnectionRefused) {
  TempDir dir;
  const std::string path = dir.path() + "/stale.sock";
  // A socket file left behind by a dead daemon: bound, never listening.
  const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
  sockaddr_un address{};
  address.sun_family = AF_UNIX;
  std::strncpy(address.sun_path, path.c_str(), sizeof(address.sun_path) - 1);
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)), 0);
  std::string error;
  EXPECT_EQ(ControlClient::Connect(path, 1s, &error), nullptr);
  EXPECT_NE(error.find("nobody listening on " + path), std::string::npos) << error;
  ::close(fd);
}

// Connect()'s error, as an unprivileged user: as root, from a child that drops to "nobody"
// (root bypasses file permissions).
std::string ConnectErrorAsUnprivileged(const std::string& path) {
  std::string error;
  if (::geteuid() != 0) {
    EXPECT_EQ(ControlClient::Connect(path, 1s, &error), nullptr);
    return error;
  }
  int fds[2];
  if (::pipe(fds) != 0) return "pipe failed";
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::close(fds[0]);
    if (::setgroups(0, nullptr) != 0 || ::setresgid(65534, 65534, 65534) != 0 ||
        ::setresuid(65534, 65534, 65534) != 0) {
      _exit(2);
    }
    auto client = ControlClient::Connect(path, 1s, &error);
    if (client) error = "connected";
    const ssize_t ignored = ::write(fds[1], error.data(), error.size());
    (void)ignored;
    _exit(0);
  }
  ::close(fds[1]);
  char buffer[1024];
  ssize_t n;
  while ((n = ::read(fds[0], buffer, sizeof(buffer))) > 0) error.append(buffer, n);
  ::close(fds[0]);
  int status = 0;
  ::waitpid(pid, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << "could not drop privileges";
  return error;
}

TEST(ControlClientTest, PermissionDeniedNamesThePathAndTheGroup) {
  TempDir dir;
  FakeServer server(dir.path(), Echo);
  ASSERT_EQ(::chmod(dir.path().c_str(), 0755), 0);
  ASSERT_EQ(::chmod(server.path().c_str(), 0600), 0);  // the daemon's socket, not our group
  EXPECT_EQ(ConnectErrorAsUnprivileged(server.path()),
            "permission denied on " + server.path() + " (are you in the calibd group?)");
}

TEST(ControlClientTest, OverlongSocketPathIsAnError) {
  const std::string path = "/tmp/" + std::string(200, 'x') + ".sock";
  std::string error;
  EXPECT_EQ(ControlClient::Connect(path, 1s, &error), nullptr);
  EXPECT_NE(error.find("bytes long"), std::string::npos) << error;
}

TEST(ControlClientTest, AssignsFreshIdsAndMatchesRepliesById) {
  TempDir dir;
  // Before each real reply, a reply to some other request that nobody waits for.
  FakeServer server(dir.path(), [](const json& request, Peer* peer) {
    peer->SendJson(OkReply("not-yours", {{"stale", true}}));
    Echo(request, peer);
  });
  std::string error;
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;

  auto first = client->Call({{"cmd", "status"}}, 2s, &error);
  ASSERT_TRUE(first) << error;
  auto second = client->Call({{"cmd", "get_result"}, {"id", nullptr}}, 2s, &error);
  ASSERT_TRUE(second) << error;
  auto named = client->Call({{"cmd", "reset"}, {"id", {{"mine", 7}}}}, 2s, &error);
  ASSERT_TRUE(named) << error;

  EXPECT_TRUE((*first)["id"].is_number_integer());
  EXPECT_TRUE((*second)["id"].is_number_integer());
  EXPECT_NE((*first)["id"], (*second)["id"]);
  EXPECT_EQ((*first)["cmd"], "status");
  EXPECT_EQ((*second)["cmd"], "get_result");
  EXPECT_EQ((*named)["id"], json({{"mine", 7}}));
  EXPECT_EQ((*named)["cmd"], "reset");
  EXPECT_FALSE(first->contains("stale"));

  const auto requests = server.requests();
  ASSERT_EQ(requests.size(), 3u);
  EXPECT_EQ(requests[0]["id"], (*first)["id"]);
  EXPECT_EQ(requests[1]["id"], (*second)["id"]);
  EXPECT_EQ(requests[2]["id"], json({{"mine", 7}}));
}

TEST(ControlClientTest, ErrorRepliesAreRepliesNotFailures) {
  TempDir dir;
  FakeServer server(dir.path(), [](const json& request, Peer* peer) {
    peer->SendJson(ErrorReply(request["id"], {ControlErrorCode::kInvalidState, "not now"}));
  });
  std::string error;
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  auto reply = client->Call({{"cmd", "calibrate"}}, 2s, &error);
  ASSERT_TRUE(reply) << error;
  EXPECT_EQ(error, "");
  EXPECT_EQ((*reply)["ok"], false);
  EXPECT_EQ((*reply)["error"]["code"], "invalid_state");
}

TEST(ControlClientTest, NullIdErrorReplyAnswersTheCallWaiting) {
  TempDir dir;
  FakeServer server(dir.path(), [](const json&, Peer* peer) {
    peer->SendJson(ErrorReply(nullptr, LineTooLongError()));
  });
  std::string error;
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  auto reply = client->Call({{"cmd", "status"}}, 2s, &error);
  ASSERT_TRUE(reply) << error;
  EXPECT_EQ((*reply)["error"]["code"], "line_too_long");
}

TEST(ControlClientTest, EventsInterleavedWithRepliesAreQueuedInOrder) {
  TempDir dir;
  FakeServer server(dir.path(), [](const json& request, Peer* peer) {
    if (request["cmd"] == "subscribe") {
      peer->SendJson(EventMessage("state", {{"n", 1}}));
      peer->SendJson(EventMessage("view", {{"n", 2}}));
      Echo(request, peer);
      peer->SendJson(EventMessage("progress", {{"n", 3}}));
    } else {
      // Event and reply in one write.
      peer->Send(ToControlLine(EventMessage("result", {{"n", 4}})) +
                 ToControlLine(OkReply(request["id"], {{"cmd", request["cmd"]}})) +
                 ToControlLine(EventMessage("drift", {{"n", 5}})));
    }
  });
  std::string error;
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  auto subscribed = client->Call({{"cmd", "subscribe"}}, 2s, &error);
  ASSERT_TRUE(subscribed) << error;
  EXPECT_EQ((*subscribed)["cmd"], "subscribe");
  auto status = client->Call({{"cmd", "status"}}, 2s, &error);
  ASSERT_TRUE(status) << error;
  EXPECT_EQ((*status)["cmd"], "status");
  // 1 and 2 came before the first reply, 3 and 4 before the second: queued.
  EXPECT_GE(client->queued_events(), 4u);

  const std::vector<std::string> kinds = {"state", "view", "progress", "result", "drift"};
  for (int n = 1; n <= 5; ++n) {
    json event;
    ASSERT_TRUE(client->NextEvent(&event, 2s, &error)) << "event " << n << ": " << error;
    EXPECT_EQ(event["n"], n);
    EXPECT_EQ(event["event"], kinds[n - 1]);
  }
  json event;
  EXPECT_FALSE(client->NextEvent(&event, 0ms, &error));
  EXPECT_EQ(error, "");
  EXPECT_TRUE(client->connected());
}

TEST(ControlClientTest, ReplySplitAcrossManyWritesIsReassembled) {
  TempDir dir;
  // A reply of about 200 KB (more than the 64 KiB the daemon accepts from clients) with
  // multi-byte UTF-8, written in pieces of 1 to 700 bytes with pauses.
  std::string big;
  for (int i = 0; i < 20000; ++i) big += "mm\xC2\xB5-";
  FakeServer server(dir.path(), [&big](const json& request, Peer* peer) {
    const std::string line = ToControlLine(OkReply(request["id"], {{"payload", big}}));
    size_t pos = 0;
    for (size_t piece = 1; pos < line.size(); piece = piece % 700 + 1) {
      const size_t n = std::min(piece, line.size() - pos);
      peer->Send(line.substr(pos, n));
      pos += n;
      if (piece % 97 == 0) std::this_thread::sleep_for(1ms);
    }
  });
  std::string error;
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  auto reply = client->Call({{"cmd", "get_result"}}, 10s, &error);
  ASSERT_TRUE(reply) << error;
  EXPECT_EQ((*reply)["payload"], big);
}

TEST(ControlClientTest, TimeoutLeavesTheConnectionUsableAndDropsTheLateReply) {
  TempDir dir;
  std::atomic<int> calls{0};
  json first_id;
  FakeServer server(dir.path(), [&](const json& request, Peer* peer) {
    if (calls++ == 0) {
      first_id = request["id"];  // answered late, before the next reply
      return;
    }
    peer->SendJson(OkReply(first_id, {{"late", true}}));
    Echo(request, peer);
  });
  std::string error;
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  auto lost = client->Call({{"cmd", "status"}}, 50ms, &error);
  EXPECT_FALSE(lost);
  EXPECT_NE(error.find("no reply from " + server.path()), std::string::npos) << error;
  EXPECT_TRUE(client->connected());

  auto reply = client->Call({{"cmd", "get_result"}}, 2s, &error);
  ASSERT_TRUE(reply) << error;
  EXPECT_EQ((*reply)["cmd"], "get_result");
  EXPECT_FALSE(reply->contains("late"));
}

TEST(ControlClientTest, NextEventTimesOutWithoutError) {
  TempDir dir;
  FakeServer server(dir.path(), Echo);
  std::string error = "stale";
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  json event;
  EXPECT_FALSE(client->NextEvent(&event, 30ms, &error));
  EXPECT_EQ(error, "");
  EXPECT_TRUE(client->connected());
}

TEST(ControlClientTest, ServerClosingTheConnectionIsAnError) {
  TempDir dir;
  FakeServer server(dir.path(), [](const json& request, Peer* peer) {
    if (request["cmd"] == "subscribe") {
      Echo(request, peer);
      peer->SendJson(EventMessage("state", {{"state", "idle"}}));
      return;
    }
    // Half a reply, then gone.
    peer->Send("{\"id\":");
    peer->Close();
  });
  std::string error;
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  ASSERT_TRUE(client->Call({{"cmd", "subscribe"}}, 2s, &error)) << error;

  auto reply = client->Call({{"cmd", "status"}}, 2s, &error);
  EXPECT_FALSE(reply);
  EXPECT_NE(error.find("closed the connection (" + server.path() + ")"), std::string::npos)
      << error;
  EXPECT_FALSE(client->connected());

  // The event received before the close is still delivered, then the close is reported.
  json event;
  ASSERT_TRUE(client->NextEvent(&event, 1s, &error)) << error;
  EXPECT_EQ(event["state"], "idle");
  EXPECT_FALSE(client->NextEvent(&event, 1s, &error));
  EXPECT_NE(error.find("closed the connection"), std::string::npos) << error;

  // Every later call fails at once with the same reason.
  EXPECT_FALSE(client->Call({{"cmd", "status"}}, 1s, &error));
  EXPECT_NE(error.find("closed the connection"), std::string::npos) << error;
}

TEST(ControlClientTest, GarbageFromTheServerFailsTheCall) {
  TempDir dir;
  FakeServer server(dir.path(), [](const json&, Peer* peer) { peer->Send("[1,2,3]\n"); });
  std::string error;
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  EXPECT_FALSE(client->Call({{"cmd", "status"}}, 2s, &error));
  EXPECT_NE(error.find("not a JSON object: [1,2,3]"), std::string::npos) << error;
}

// What the peer sends is quoted escaped and short: no terminal control sequence or invalid
// UTF-8 reaches the operator's screen through calibctl's error line.
TEST(ControlClientTest, GarbageIsQuotedEscapedAndShort) {
  TempDir dir;
  FakeServer server(dir.path(), Echo, "\x1b[2J\xff" + std::string(100, 'x') + "\n");
  std::string error;
  EXPECT_EQ(ControlClient::Connect(server.path(), 2s, &error), nullptr);
  EXPECT_NE(error.find("not a JSON object: \\x1B[2J\\xFFxxx"), std::string::npos) << error;
  EXPECT_EQ(error.find('\x1b'), std::string::npos);
  EXPECT_EQ(error.find('\xff'), std::string::npos);
  EXPECT_NE(error.find("x..."), std::string::npos) << error;
  EXPECT_LT(error.size(), 200u);
}

TEST(ControlClientTest, BadRequestsAreRefusedWithoutSending) {
  TempDir dir;
  FakeServer server(dir.path(), Echo);
  std::string error;
  auto client = ControlClient::Connect(server.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  EXPECT_FALSE(client->Call(json::array({1}), 1s, &error));
  EXPECT_NE(error.find("must be a JSON object, got array"), std::string::npos) << error;
  EXPECT_FALSE(client->Call({{"cmd", "status"}, {"pad", std::string(kMaxControlLineBytes, 'x')}},
                            1s, &error));
  EXPECT_NE(error.find("the daemon accepts at most 65536"), std::string::npos) << error;
  // Still usable, and the server saw neither.
  ASSERT_TRUE(client->Call({{"cmd", "status"}}, 2s, &error)) << error;
  EXPECT_EQ(server.requests().size(), 1u);
}

// Issue #12 item 1 (a peer's behaviour): json::value() threw type_error on a refusal whose
// code is not a string and on an "ok" that is not a boolean; whatever answers on the socket,
// the client returns an error value and never throws.
TEST(ControlClientTest, WrongTypesFromThePeerAreErrorsNotExceptions) {
  TempDir dir;
  FakeServer refusal(dir.path(), Echo,
                     R"({"ok":false,"error":{"code":5,"message":[1]}})"
                     "\n");
  std::string error;
  EXPECT_EQ(ControlClient::Connect(refusal.path(), 2s, &error), nullptr);
  EXPECT_EQ(error, "the daemon at " + refusal.path() + " refused the connection: ?: ?");

  TempDir dir2;
  FakeServer odd_ok(dir2.path(), [](const json& request, Peer* peer) {
    peer->Send(R"({"id":null,"ok":"no"})"
               "\n");  // not our reply: ignored
    peer->SendJson(OkReply(request["id"], {{"state", "idle"}}));
  });
  auto client = ControlClient::Connect(odd_ok.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  const auto reply = client->Call({{"cmd", "status"}}, 2s, &error);
  ASSERT_TRUE(reply) << error;
  EXPECT_EQ((*reply)["state"], "idle");
}

TEST(ControlClientTest, ALineNestedMillionsDeepIsAnErrorNotAStackOverflow) {
  TempDir dir;
  const size_t depth = 4 * 1000 * 1000;
  const std::string deep = "{\"a\":" + std::string(depth, '[') + std::string(depth, ']') + "}\n";
  FakeServer greeting(dir.path(), Echo, deep);
  std::string error;
  EXPECT_EQ(ControlClient::Connect(greeting.path(), 10s, &error), nullptr);
  EXPECT_NE(error.find("nested deeper than 256 levels"), std::string::npos) << error;

  TempDir dir2;
  FakeServer reply(dir2.path(), [&](const json&, Peer* peer) { peer->Send(deep); });
  auto client = ControlClient::Connect(reply.path(), 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  EXPECT_FALSE(client->Call({{"cmd", "status"}}, 10s, &error));
  EXPECT_NE(error.find("nested deeper than 256 levels"), std::string::npos) << error;
}

// The client against the daemon's real server (daemon/control_server.h): the greeting,
// a reply through its handler, a refusal by the server itself, and published events.
TEST(ControlClientTest, WorksWithTheRealControlServer) {
  TempDir dir;
  ControlServerOptions options;
  options.socket_path = dir.path() + "/calibd.sock";
  options.daemon_version = "real";
  options.policy.daemon_uid = ::getuid();
  std::string error;
  auto server = ControlServer::Start(
      options,
      [](const ControlRequest& request, const PeerCredentials&) {
        return OkReply(request.id, {{"state", "idle"}});
      },
      &error);
  ASSERT_NE(server, nullptr) << error;
  auto client = ControlClient::Connect(options.socket_path, 2s, &error);
  ASSERT_NE(client, nullptr) << error;
  EXPECT_EQ(client->greeting()["daemon_version"], "real");

  auto status = client->Call({{"cmd", "status"}}, 2s, &error);
  ASSERT_TRUE(status) << error;
  EXPECT_EQ((*status)["ok"], true);
  EXPECT_EQ((*status)["state"], "idle");
  auto unknown = client->Call({{"cmd", "frobnicate"}}, 2s, &error);
  ASSERT_TRUE(unknown) << error;
  EXPECT_EQ((*unknown)["error"]["code"], "unknown_cmd");

  auto subscribed = client->Call({{"cmd", "subscribe"}, {"events", {"view"}}}, 2s, &error);
  ASSERT_TRUE(subscribed) << error;
  EXPECT_EQ((*subscribed)["ok"], true) << subscribed->dump();
  server->Publish("progress", {{"iteration", 1}});  // not asked for
  server->Publish("view", {{"frame", 7}});
  json event;
  ASSERT_TRUE(client->NextEvent(&event, 2s, &error)) << error;
  EXPECT_EQ(event["event"], "view");
  EXPECT_EQ(event["frame"], 7);

  server->Stop();
  EXPECT_FALSE(client->NextEvent(&event, 2s, &error));
  EXPECT_NE(error.find(options.socket_path), std::string::npos) << error;
  EXPECT_FALSE(client->connected());
}

}  // namespace
}  // namespace calibd
