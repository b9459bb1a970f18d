// The control server over real Unix sockets: a fake handler stands in for the daemon and a
// raw-socket client (below) for calibctl, so every byte on the wire is the test's own.
#include "daemon/control_server.h"

#include <fcntl.h>
#include <poll.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <mutex>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

namespace calibd {
namespace {

using json = nlohmann::json;
using Clock = std::chrono::steady_clock;

constexpr const char* kVersion = "9.9.9-test";

std::string UniqueSocketPath() {
  static std::atomic<int> n{0};
  return "/tmp/calibd-srv-" + std::to_string(::getpid()) + "-" + std::to_string(n++) + ".sock";
}

sockaddr_un Address(const std::string& path) {
  sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  std::memcpy(addr.sun_path, path.data(), std::min(path.size(), sizeof(addr.sun_path) - 1));
  return addr;
}

// Waits (bounded) until `done` holds; false on timeout.
bool WaitFor(const std::function<bool()>& done, int timeout_ms = 5000) {
  const auto deadline = Clock::now() + std::chrono::milliseconds(timeout_ms);
  while (!done()) {
    if (Clock::now() > deadline) return false;
    std::this_thread::sleep_for(std::chrono::microseconds(200));
  }
  return true;
}

// A minimal blocking client on a raw socket: what calibctl does, without its code.
class RawClient {
 public:
  RawClient() = default;
  RawClient(const RawClient&) = delete;
  RawClient& operator=(const RawClient&) = delete;
  ~RawClient() { Close(); }

  bool Connect(const std::string& path) {
    Close();
    fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd_ < 0) return false;
    const sockaddr_un addr = Address(path);
    return ::connect(fd_, reinterpret_cast<const sockaddr*>(&addr), sizeof(addr)) == 0;
  }
  // Connects and reads the greeting; false if either fails or the greeting is wrong.
  bool ConnectGreeted(const std::string& path) {
    if (!Connect(path)) return false;
    std::optional<json> hello = ReadJson();
    return hello && *hello == GreetingMessage(kVersion);
  }

  bool Send(std::string_view bytes) {
    while (!bytes.empty()) {
      const ssize_t n = ::send(fd_, bytes.data(), bytes.size(), MSG_NOSIGNAL);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) return false;
      bytes.remove_prefix(static_cast<size_t>(n));
    }
    return true;
  }

  // The next line without its '\n'; nullopt on end of stream, error or timeout.
  std::optional<std::string> ReadLine(int timeout_ms = 5000) {
    const auto deadline = Clock::now() + std::chrono::milliseconds(timeout_ms);
    while (true) {
      const size_t nl = buffer_.find('\n', scanned_);
      if (nl != std::string::npos) {
        std::string line = buffer_.substr(0, nl);
        buffer_.erase(0, nl + 1);
        scanned_ = 0;
        return line;
      }
      scanned_ = buffer_.size();
      if (eof_) return std::nullopt;
      const auto left =
          std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
      if (left.count() <= 0) return std::nullopt;
      pollfd p{fd_, POLLIN, 0};
      const int rc = ::poll(&p, 1, static_cast<int>(left.count()));
      if (rc < 0 && errno == EINTR) continue;
      if (rc <= 0) return std::nullopt;
      char chunk[65536];
      const ssize_t n = ::recv(fd_, chunk, sizeof(chunk), 0);
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) {
        eof_ = true;
        continue;
      }
      buffer_.append(chunk, static_cast<size_t>(n));
    }
  }
  std::optional<json> ReadJson(int timeout_ms = 5000) {
    std::optional<std::string> line = ReadLine(timeout_ms);
    if (!line) return std::nullopt;
    json j = json::parse(*line, nullptr, /*allow_exceptions=*/false);
    if (j.is_discarded()) {
      ADD_FAILURE() << "the server sent a line that is not JSON: " << line->substr(0, 200);
      return std::nullopt;
    }
    return j;
  }
  // Sends one request line and reads the next line.
  std::optional<json> Ask(const std::string& request_line) {
    if (!Send(request_line + "\n")) return std::nullopt;
    return ReadJson();
  }
  // True once the server has closed the connection (data before the end is discarded).
  bool WaitClosed(int timeout_ms = 5000) {
    while (ReadLine(timeout_ms)) {
    }
    return eof_;
  }

  void ShutdownWrite() { ::shutdown(fd_, SHUT_WR); }
  void Close() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
    buffer_.clear();
    scanned_ = 0;
    eof_ = false;
  }
  int fd() const { return fd_; }

 private:
  int fd_ = -1;
  std::string buffer_;
  size_t scanned_ = 0;
  bool eof_ = false;
};

std::string ErrorCode(const json& reply) {
  if (!reply.is_object() || !reply.contains("error")) return "<no error>";
  return reply["error"].value("code", "<no code>");
}

class ControlServerTest : public ::testing::Test {
 protected:
  void SetUp() override { path_ = UniqueSocketPath(); }
  void TearDown() override {
    server_.reset();
    ::unlink(path_.c_str());
  }

  ControlServerOptions Options() const {
    ControlServerOptions options;
    options.socket_path = path_;
    options.daemon_version = kVersion;
    options.policy.daemon_uid = ::getuid();
    return options;
  }

  // The fake daemon: counts its calls and echoes the command's name.
  ControlServer::Handler FakeHandler() {
    return [this](const ControlRequest& request, const PeerCredentials& peer) {
      ++handler_calls_;
      json data = {{"cmd", ControlCommandName(request.command)}, {"peer_uid", peer.uid}};
      if (request.command == ControlCommand::kSave) data["force"] = request.force;
      return OkReply(request.id, data);
    };
  }

  void StartServer(const ControlServerOptions& options) {
    std::string error;
    server_ = ControlServer::Start(options, FakeHandler(), &error);
    ASSERT_NE(server_, nullptr) << error;
  }
  void StartServer() { StartServer(Options()); }

  std::string path_;
  std::atomic<int> handler_calls_{0};
  std::unique_ptr<ControlServer> server_;
};

TEST_F(ControlServerTest, GreetsOnConnect) {
  StartServer();
  RawClient client;
  ASSERT_TRUE(client.Connect(path_));
  std::optional<json> hello = client.ReadJson();
  ASSERT_TRUE(hello);
  EXPECT_EQ(*hello, GreetingMessage(kVersion));
  EXPECT_EQ((*hello)["protocol_version"], kControlProtocolVersion);
  EXPECT_FALSE(hello->contains("ok"));
  EXPECT_TRUE(WaitFor([&] { return server_->stats().clients_connected == 1; }));
  EXPECT_EQ(server_->stats().clients_accepted, 1u);
}

TEST_F(ControlServerTest, StatusGoesToTheHandlerAndEchoesTheId) {
  StartServer();
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  std::optional<json> reply = client.Ask(R"({"id":{"n":[1,"two"]},"cmd":"status"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], json({{"n", {1, "two"}}}));
  EXPECT_EQ((*reply)["ok"], true);
  EXPECT_EQ((*reply)["cmd"], "status");
  EXPECT_EQ((*reply)["peer_uid"], ::getuid());
  EXPECT_EQ(handler_calls_.load(), 1);

  reply = client.Ask(R"({"cmd":"get_result"})");  // no id: null echoed
  ASSERT_TRUE(reply);
  EXPECT_TRUE((*reply)["id"].is_null());
  EXPECT_EQ((*reply)["cmd"], "get_result");
  const ControlServer::Stats stats = server_->stats();
  EXPECT_EQ(stats.requests_handled, 2u);
  EXPECT_EQ(stats.handler_calls, 2u);
}

TEST_F(ControlServerTest, PipelinedRequestsInOneWriteAreAnsweredInOrder) {
  StartServer();
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  // Good and bad lines mixed: errors answered by the server must keep their place too.
  std::string batch;
  for (int i = 0; i < 40; ++i) {
    if (i % 5 == 3) {
      batch += "{\"id\":" + std::to_string(i) + ",\"cmd\":\"nope\"}\n";
    } else if (i % 5 == 4) {
      batch += "{\"id\":" + std::to_string(i) + ",\"cmd\":\"subscribe\",\"events\":[\"state\"]}\n";
    } else {
      batch += "{\"id\":" + std::to_string(i) + ",\"cmd\":\"" + (i % 2 == 0 ? "status" : "save") +
               "\"}\r\n";
    }
  }
  ASSERT_TRUE(client.Send(batch));
  for (int i = 0; i < 40; ++i) {
    std::optional<json> reply = client.ReadJson();
    ASSERT_TRUE(reply) << "reply " << i;
    EXPECT_EQ((*reply)["id"], i);
    if (i % 5 == 3) {
      EXPECT_EQ(ErrorCode(*reply), "unknown_cmd");
    } else if (i % 5 == 4) {
      EXPECT_EQ((*reply)["events"], json({"state"}));
    } else {
      EXPECT_EQ((*reply)["cmd"], i % 2 == 0 ? "status" : "save");
    }
  }
  EXPECT_EQ(server_->stats().requests_handled, 40u);
}

TEST_F(ControlServerTest, BadInputsGetTheirErrorAndTheConnectionGoesOn) {
  StartServer();
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  struct Case {
    std::string line;
    std::string code;
    json id;
  };
  const std::vector<Case> cases = {
      {R"({"id":1,"cmd":)", "invalid_json", nullptr},
      {"not json at all", "invalid_json", nullptr},
      {R"([1,2,3])", "not_an_object", nullptr},
      {R"("status")", "not_an_object", nullptr},
      {R"({"id":3})", "missing_cmd", 3},
      {R"({"id":4,"cmd":"fly"})", "unknown_cmd", 4},
      {R"({"id":5,"cmd":7})", "bad_argument", 5},
      {R"({"id":6,"cmd":"save","force":"yes"})", "bad_argument", 6},
      {R"({"id":7,"cmd":"subscribe","events":["weather"]})", "bad_argument", 7},
      {R"({"id":8,"cmd":"status","verbose":true})", "bad_argument", 8},
      {std::string("{\"id\":9,\"cmd\":\"st\xff\"}"), "invalid_json", nullptr},  // not UTF-8
  };
  for (const Case& c : cases) {
    std::optional<json> reply = client.Ask(c.line);
    ASSERT_TRUE(reply) << c.line;
    EXPECT_EQ((*reply)["ok"], false) << c.line;
    EXPECT_EQ(ErrorCode(*reply), c.code) << c.line << " -> " << reply->dump();
    EXPECT_EQ((*reply)["id"], c.id) << c.line;
    EXPECT_FALSE((*reply)["error"].value("message", "").empty()) << c.line;
    // Still usable.
    std::optional<json> status = client.Ask(R"({"id":"after","cmd":"status"})");
    ASSERT_TRUE(status) << "after " << c.line;
    EXPECT_EQ((*status)["ok"], true);
    EXPECT_EQ((*status)["id"], "after");
  }
  EXPECT_EQ(handler_calls_.load(), static_cast<int>(cases.size()));
  const ControlServer::Stats stats = server_->stats();
  EXPECT_EQ(stats.request_errors, cases.size());
  EXPECT_EQ(stats.requests_handled, 2 * cases.size());
}

TEST_F(ControlServerTest, ATooLongLineIsRefusedAndTheNextRequestWorks) {
  StartServer();
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  const std::string huge =
      "{\"id\":1,\"cmd\":\"status\",\"pad\":\"" + std::string(70 * 1024, 'x') + "\"}";
  ASSERT_TRUE(client.Send(huge + "\n" + R"({"id":2,"cmd":"status"})" + "\n"));
  std::optional<json> reply = client.ReadJson();
  ASSERT_TRUE(reply);
  EXPECT_EQ(ErrorCode(*reply), "line_too_long");
  EXPECT_TRUE((*reply)["id"].is_null());
  reply = client.ReadJson();
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], 2);
  EXPECT_EQ((*reply)["ok"], true);
  EXPECT_EQ(server_->stats().lines_too_long, 1u);
  EXPECT_EQ(handler_calls_.load(), 1);
}

TEST_F(ControlServerTest, ALineSplitAcrossManyTinyWritesIsOneRequest) {
  StartServer();
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  const std::string line = "{\"id\":\"tiny\",\"cmd\":\"save\",\"force\":true}\n";
  for (char ch : line) {
    ASSERT_TRUE(client.Send(std::string_view(&ch, 1)));
    std::this_thread::sleep_for(std::chrono::milliseconds(1));  // separate segments
  }
  std::optional<json> reply = client.ReadJson();
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], "tiny");
  EXPECT_EQ((*reply)["cmd"], "save");
  EXPECT_EQ((*reply)["force"], true);
  EXPECT_EQ(handler_calls_.load(), 1);
}

TEST_F(ControlServerTest, APeerThatDisconnectsMidLineIsForgotten) {
  StartServer();
  {
    RawClient client;
    ASSERT_TRUE(client.ConnectGreeted(path_));
    ASSERT_TRUE(client.Send(R"({"id":1,"cmd":"sta)"));
  }
  {
    // And one that shuts its side after a complete request still gets the reply.
    RawClient client;
    ASSERT_TRUE(client.ConnectGreeted(path_));
    ASSERT_TRUE(client.Send(std::string(R"({"id":2,"cmd":"status"})") + "\n" + R"({"id":3,"cm)"));
    client.ShutdownWrite();
    std::optional<json> reply = client.ReadJson();
    ASSERT_TRUE(reply);
    EXPECT_EQ((*reply)["id"], 2);
    EXPECT_TRUE(client.WaitClosed());
  }
  EXPECT_TRUE(WaitFor([&] { return server_->stats().clients_connected == 0; }));
  RawClient other;
  ASSERT_TRUE(other.ConnectGreeted(path_));
  std::optional<json> reply = other.Ask(R"({"id":4,"cmd":"status"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], 4);
  EXPECT_EQ(handler_calls_.load(), 2);
  EXPECT_EQ(server_->stats().clients_accepted, 3u);
}

TEST_F(ControlServerTest, AHandlerThatThrowsIsAnInternalError) {
  ControlServerOptions options = Options();
  std::string error;
  server_ = ControlServer::Start(
      options,
      [](const ControlRequest& request, const PeerCredentials&) -> json {
        if (request.command == ControlCommand::kSave) throw std::runtime_error("disk full");
        if (request.command == ControlCommand::kReset) return json::array();
        return OkReply(request.id);
      },
      &error);
  ASSERT_NE(server_, nullptr) << error;
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  std::optional<json> reply = client.Ask(R"({"id":1,"cmd":"save"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ(ErrorCode(*reply), "internal");
  EXPECT_EQ((*reply)["id"], 1);
  EXPECT_NE((*reply)["error"]["message"].get<std::string>().find("disk full"), std::string::npos);
  reply = client.Ask(R"({"id":2,"cmd":"reset"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ(ErrorCode(*reply), "internal");
  reply = client.Ask(R"({"id":3,"cmd":"status"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["ok"], true);
}

// --- permissions --------------------------------------------------------------------------

struct ChildRun {
  std::string output;  // everything the child read from the socket
  int exit_status = -1;
};

// Takes the given supplementary groups, gid and uid in a forked child, with raw system calls
// only: the parent has other threads (the server's), so glibc's setuid() would try to signal
// them, and the child may not allocate or lock. False if any call fails.
bool BecomeInChild(uint32_t uid, uint32_t gid, const std::vector<gid_t>& groups) {
  return ::syscall(SYS_setgroups, groups.size(), groups.empty() ? nullptr : groups.data()) == 0 &&
         ::syscall(SYS_setresgid, gid, gid, gid) == 0 &&
         ::syscall(SYS_setresuid, uid, uid, uid) == 0;
}

// Forks a child that takes the given uid, gid and supplementary groups, connects to `path`,
// sends `request`, and reads until it has seen `lines` newlines; the parent gets what it read
// through a pipe. The child uses only raw system calls: no allocation, no locks, no stdio.
ChildRun RunClientAs(const std::string& path, uint32_t uid, uint32_t gid,
                     const std::string& request, int lines, const std::vector<gid_t>& groups = {}) {
  ChildRun run;
  const sockaddr_un addr = Address(path);
  int pipe_fds[2];
  if (::pipe2(pipe_fds, O_CLOEXEC) != 0) return run;
  const pid_t pid = ::fork();
  if (pid < 0) return run;
  if (pid == 0) {
    ::close(pipe_fds[0]);
    if (!BecomeInChild(uid, gid, groups)) ::_exit(2);
    const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
    if (fd < 0) ::_exit(5);
    timeval tv{5, 0};
    ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
    if (::connect(fd, reinterpret_cast<const sockaddr*>(&addr), sizeof(addr)) != 0) ::_exit(6);
    size_t sent = 0;
    while (sent < request.size()) {
      const ssize_t n = ::write(fd, request.data() + sent, request.size() - sent);
      if (n <= 0) ::_exit(7);
      sent += static_cast<size_t>(n);
    }
    char buf[4096];
    int seen = 0;
    while (seen < lines) {
      const ssize_t n = ::read(fd, buf, sizeof(buf));
      if (n <= 0) break;
      for (ssize_t i = 0; i < n; ++i) seen += buf[i] == '\n';
      if (::write(pipe_fds[1], buf, static_cast<size_t>(n)) != n) ::_exit(8);
    }
    ::_exit(seen >= lines ? 0 : 9);
  }
  ::close(pipe_fds[1]);
  const auto deadline = Clock::now() + std::chrono::seconds(10);
  char buf[4096];
  while (Clock::now() < deadline) {
    pollfd p{pipe_fds[0], POLLIN, 0};
    if (::poll(&p, 1, 200) <= 0) continue;
    const ssize_t n = ::read(pipe_fds[0], buf, sizeof(buf));
    if (n <= 0) break;
    run.output.append(buf, static_cast<size_t>(n));
  }
  ::close(pipe_fds[0]);
  int status = 0;
  if (Clock::now() >= deadline) ::kill(pid, SIGKILL);
  ::waitpid(pid, &status, 0);
  run.exit_status = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  return run;
}

std::vector<json> JsonLines(const std::string& text) {
  std::vector<json> out;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) out.push_back(json::parse(line, nullptr, false));
  return out;
}

TEST_F(ControlServerTest, MutatingCommandsNeedPermissionByUidOrGid) {
  if (::geteuid() != 0) {
    // Without root the child cannot change uid; the same rule is checked by making the
    // daemon's own uid one that is not ours instead.
    ControlServerOptions options = Options();
    options.policy.daemon_uid = ::getuid() + 1000;
    StartServer(options);
    RawClient client;
    ASSERT_TRUE(client.ConnectGreeted(path_));
    std::optional<json> reply = client.Ask(R"({"id":1,"cmd":"start_capture"})");
    ASSERT_TRUE(reply);
    EXPECT_EQ(ErrorCode(*reply), "permission_denied");
    EXPECT_EQ(handler_calls_.load(), 0);
    reply = client.Ask(R"({"id":2,"cmd":"status"})");
    ASSERT_TRUE(reply);
    EXPECT_EQ((*reply)["ok"], true);
    server_.reset();
    options.policy.allow_uids = {static_cast<uint32_t>(::getuid())};
    StartServer(options);
    ASSERT_TRUE(client.ConnectGreeted(path_));
    reply = client.Ask(R"({"id":3,"cmd":"start_capture"})");
    ASSERT_TRUE(reply);
    EXPECT_EQ((*reply)["ok"], true);
    GTEST_SKIP() << "not root: checked with a foreign daemon_uid instead of setuid children";
  }
  ControlServerOptions options = Options();
  options.socket_mode = 0666;  // the children are not in root's group; the policy is tested
  options.policy.allow_uids = {4242, 65534};  // 65534 (nobody) is never granted by a list
  options.policy.allow_gids = {4300};
  StartServer(options);
  const std::string requests =
      std::string(R"({"id":1,"cmd":"start_capture"})") + "\n" + R"({"id":2,"cmd":"status"})" + "\n";
  struct Case {
    uint32_t uid, gid;
    bool allowed;
  };
  const std::vector<Case> cases = {
      {65534, 65534, false},  // nobody
      {4242, 4242, true},     // listed uid
      {4243, 4300, true},     // listed gid
      {4244, 4244, false},    // neither
  };
  int expected_calls = 0;
  for (const Case& c : cases) {
    SCOPED_TRACE("uid " + std::to_string(c.uid) + " gid " + std::to_string(c.gid));
    const ChildRun run = RunClientAs(path_, c.uid, c.gid, requests, 3);
    ASSERT_EQ(run.exit_status, 0) << run.output;
    const std::vector<json> lines = JsonLines(run.output);
    ASSERT_EQ(lines.size(), 3u) << run.output;
    EXPECT_EQ(lines[0], GreetingMessage(kVersion));
    EXPECT_EQ(lines[1]["id"], 1);
    if (c.allowed) {
      EXPECT_EQ(lines[1]["ok"], true) << lines[1].dump();
      EXPECT_EQ(lines[1]["peer_uid"], c.uid);
      ++expected_calls;
    } else {
      EXPECT_EQ(ErrorCode(lines[1]), "permission_denied");
      const std::string message = lines[1]["error"]["message"];
      EXPECT_NE(message.find("uid " + std::to_string(c.uid)), std::string::npos) << message;
    }
    // Read-only works for everybody.
    EXPECT_EQ(lines[2]["id"], 2);
    EXPECT_EQ(lines[2]["ok"], true);
    EXPECT_EQ(lines[2]["peer_uid"], c.uid);
    ++expected_calls;
    EXPECT_EQ(handler_calls_.load(), expected_calls);
  }
  EXPECT_EQ(server_->stats().permission_denied, 2u);
}

// Issue #12 item 13: allow_gids matched only the primary gid, not the groups a user is in.
TEST_F(ControlServerTest, ASupplementaryGroupInAllowGidsGrantsMutatingCommands) {
  if (::geteuid() != 0) GTEST_SKIP() << "needs root to fork children with other groups";
  ControlServerOptions options = Options();
  options.socket_mode = 0666;
  options.policy.allow_gids = {4300};
  StartServer(options);
  const std::string request = std::string(R"({"id":1,"cmd":"start_capture"})") + "\n";
  // Primary gid 4301 is not listed; the supplementary group 4300 is.
  ChildRun run = RunClientAs(path_, 4245, 4301, request, 2, {4302, 4300});
  ASSERT_EQ(run.exit_status, 0) << run.output;
  std::vector<json> lines = JsonLines(run.output);
  ASSERT_EQ(lines.size(), 2u) << run.output;
  EXPECT_EQ(lines[1]["ok"], true) << lines[1].dump();
  EXPECT_EQ(handler_calls_.load(), 1);
  // In neither: refused, and the message names the groups it saw.
  run = RunClientAs(path_, 4245, 4301, request, 2, {4302});
  ASSERT_EQ(run.exit_status, 0) << run.output;
  lines = JsonLines(run.output);
  ASSERT_EQ(lines.size(), 2u) << run.output;
  EXPECT_EQ(ErrorCode(lines[1]), "permission_denied");
  EXPECT_NE(lines[1]["error"]["message"].get<std::string>().find("(gid 4301, groups 4302)"),
            std::string::npos)
      << lines[1].dump();
  EXPECT_EQ(handler_calls_.load(), 1);
}

// --- connection limits --------------------------------------------------------------------

// A connection held by a forked child with another uid: it connects, sends `send` (if any)
// at once, and relays everything the server sends to the parent through a pipe, which it
// closes when the server closes the connection; it sends nothing else and lives until killed
// (destroyed), or with the test process (PR_SET_PDEATHSIG). The constructor reads the first
// line: the greeting, or a refusal.
class HeldConnection {
 public:
  HeldConnection(const std::string& path, uint32_t uid, const std::string& send = "") {
    const sockaddr_un addr = Address(path);
    const pid_t parent = ::getpid();
    int out[2];
    if (::pipe2(out, O_CLOEXEC) != 0) return;
    pid_ = ::fork();
    if (pid_ == 0) {
      // Only the pipe is kept: the server's own sockets (accepted in this process) must not
      // live on in the child, or the server closing one would not end that connection.
      if (::syscall(SYS_close_range, 3, out[1] - 1, 0) != 0 ||
          ::syscall(SYS_close_range, out[1] + 1, ~0U, 0) != 0) {
        ::_exit(6);
      }
      if (!BecomeInChild(uid, uid, {})) ::_exit(2);
      // After the uid change, which clears the parent-death signal.
      ::prctl(PR_SET_PDEATHSIG, SIGKILL);
      if (::getppid() != parent) ::_exit(5);
      const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
      if (fd < 0) ::_exit(3);
      if (::connect(fd, reinterpret_cast<const sockaddr*>(&addr), sizeof(addr)) != 0) ::_exit(3);
      size_t sent = 0;
      while (sent < send.size()) {
        const ssize_t n = ::write(fd, send.data() + sent, send.size() - sent);
        if (n <= 0) ::_exit(4);
        sent += static_cast<size_t>(n);
      }
      char buf[4096];
      ssize_t n;
      while ((n = ::read(fd, buf, sizeof(buf))) > 0) {
        if (::write(out[1], buf, static_cast<size_t>(n)) != n) ::_exit(4);
      }
      ::close(out[1]);         // the server closed the connection
      while (true) ::pause();  // until killed
    }
    ::close(out[1]);
    out_fd_ = out[0];
    first_line_ = NextLine().value_or("");
  }
  ~HeldConnection() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
    if (out_fd_ >= 0) ::close(out_fd_);
  }
  HeldConnection(const HeldConnection&) = delete;
  HeldConnection& operator=(const HeldConnection&) = delete;

  json first() const { return json::parse(first_line_, nullptr, false); }
  bool greeted() const { return first() == GreetingMessage(kVersion); }

  // The next line the server sent; nullopt once it closed the connection, or on timeout.
  std::optional<std::string> NextLine(int timeout_ms = 10000) {
    const auto deadline = Clock::now() + std::chrono::milliseconds(timeout_ms);
    while (true) {
      if (const size_t nl = buffer_.find('\n'); nl != std::string::npos) {
        std::string line = buffer_.substr(0, nl);
        buffer_.erase(0, nl + 1);
        return line;
      }
      if (eof_ || Clock::now() >= deadline) return std::nullopt;
      pollfd p{out_fd_, POLLIN, 0};
      if (::poll(&p, 1, 200) <= 0) continue;
      char buf[4096];
      const ssize_t n = ::read(out_fd_, buf, sizeof(buf));
      if (n <= 0) {
        eof_ = true;
        continue;
      }
      buffer_.append(buf, static_cast<size_t>(n));
    }
  }
  // True once the server has closed the connection (lines before are discarded).
  bool WaitClosed(int timeout_ms = 10000) {
    while (NextLine(timeout_ms)) {
    }
    return eof_;
  }

 private:
  pid_t pid_ = -1;
  int out_fd_ = -1;
  std::string first_line_;
  std::string buffer_;
  bool eof_ = false;
};

// Issue #12 item 4: 128 idle connections from anyone locked everybody out, root included.
TEST_F(ControlServerTest, UnprivilegedUsersFillingTheServerNeverLockOutRootOrTheAllowedUsers) {
  if (::geteuid() != 0) GTEST_SKIP() << "needs root to fork children with other uids";
  ControlServerOptions options = Options();
  options.socket_mode = 0666;
  options.max_clients = 7;
  options.reserved_privileged = 3;
  options.max_clients_per_uid = 2;
  options.policy.allow_uids = {4242};
  StartServer(options);
  // Two users take the 4 unreserved slots with idle connections.
  std::vector<std::unique_ptr<HeldConnection>> held;
  for (uint32_t uid : {4001u, 4001u, 4002u, 4002u}) {
    held.push_back(std::make_unique<HeldConnection>(path_, uid));
    ASSERT_TRUE(held.back()->greeted()) << held.back()->first().dump();
  }
  // A third user is refused with a line naming the reserve...
  HeldConnection third(path_, 4003);
  EXPECT_EQ(ErrorCode(third.first()), "too_many_clients");
  const std::string refusal = third.first()["error"]["message"];
  EXPECT_NE(refusal.find("control.reserved_privileged = 3"), std::string::npos) << refusal;
  EXPECT_TRUE(third.first()["id"].is_null());
  // ...while root and an allowed uid still connect and are served.
  RawClient root;
  ASSERT_TRUE(root.ConnectGreeted(path_));
  std::optional<json> reply = root.Ask(R"({"id":1,"cmd":"status"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["ok"], true);
  const ChildRun allowed = RunClientAs(path_, 4242, 4242, "{\"id\":2,\"cmd\":\"reset\"}\n", 2);
  ASSERT_EQ(allowed.exit_status, 0) << allowed.output;
  const std::vector<json> lines = JsonLines(allowed.output);
  ASSERT_EQ(lines.size(), 2u) << allowed.output;
  EXPECT_EQ(lines[1]["ok"], true) << lines[1].dump();
  // The reserve is for privileged peers, not beyond max_clients: 4 + root + 2 more roots = 7.
  ASSERT_TRUE(WaitFor([&] { return server_->stats().clients_connected == 5; }));
  RawClient root2, root3, root4;
  ASSERT_TRUE(root2.ConnectGreeted(path_));
  ASSERT_TRUE(root3.ConnectGreeted(path_));
  ASSERT_TRUE(root4.Connect(path_));
  std::optional<json> full = root4.ReadJson();
  ASSERT_TRUE(full);
  EXPECT_EQ(ErrorCode(*full), "too_many_clients");
  EXPECT_NE((*full)["error"]["message"].get<std::string>().find("at most 7"), std::string::npos)
      << full->dump();
  EXPECT_TRUE(root4.WaitClosed());
  EXPECT_EQ(server_->stats().clients_refused, 2u);
}

TEST_F(ControlServerTest, ThePerUidLimitRefusesTheNextConnectionWithAClearLine) {
  if (::geteuid() != 0) GTEST_SKIP() << "needs root to fork children with other uids";
  ControlServerOptions options = Options();
  options.socket_mode = 0666;
  options.max_clients = 20;
  options.reserved_privileged = 2;
  options.max_clients_per_uid = 2;
  StartServer(options);
  auto first = std::make_unique<HeldConnection>(path_, 4001);
  HeldConnection second(path_, 4001);
  ASSERT_TRUE(first->greeted());
  ASSERT_TRUE(second.greeted());
  {
    HeldConnection over(path_, 4001);
    EXPECT_EQ(ErrorCode(over.first()), "too_many_clients");
    EXPECT_EQ(over.first()["error"]["message"],
              "too many control clients: uid 4001 already holds 2 connections, the most one user "
              "may (control.max_clients_per_uid = 2); close one and try again");
  }
  HeldConnection other_user(path_, 4002);
  EXPECT_TRUE(other_user.greeted()) << "the limit is per uid";
  // Once one of them is gone, the user may connect again.
  first.reset();
  ASSERT_TRUE(WaitFor([&] { return server_->stats().clients_connected == 2; }));
  HeldConnection again(path_, 4001);
  EXPECT_TRUE(again.greeted()) << again.first().dump();
  EXPECT_EQ(server_->stats().clients_refused, 1u);
}

TEST_F(ControlServerTest, AnIdleClientIsClosedAfterTheTimeoutASubscriberIsNot) {
  if (::geteuid() != 0) GTEST_SKIP() << "needs root to fork children with other uids";
  ControlServerOptions options = Options();
  options.socket_mode = 0666;
  options.idle_timeout_s = 0.5;
  StartServer(options);
  // Root never counts as idle: it is connected first and outlives the others.
  RawClient root;
  ASSERT_TRUE(root.ConnectGreeted(path_));
  // The subscriber sends its request with the connect, before the server could call it idle.
  HeldConnection subscriber(path_, 4001,
                            R"({"id":"s","cmd":"subscribe"})"
                            "\n");
  ASSERT_TRUE(subscriber.greeted()) << subscriber.first().dump();
  std::optional<std::string> line = subscriber.NextLine();
  ASSERT_TRUE(line);
  EXPECT_EQ(json::parse(*line)["ok"], true) << *line;

  HeldConnection silent(path_, 4002);
  HeldConnection trickle(path_, 4003, R"({"cmd":"sta)");  // an unfinished line is no request
  for (HeldConnection* idle : {&silent, &trickle}) {
    ASSERT_TRUE(idle->greeted()) << idle->first().dump();
    line = idle->NextLine(20000);
    ASSERT_TRUE(line) << "not closed as idle";
    const json closing = json::parse(*line, nullptr, false);
    EXPECT_EQ(ErrorCode(closing), "idle_timeout");
    EXPECT_TRUE(closing["id"].is_null());
    EXPECT_EQ(closing["error"]["message"],
              "closed: no request for 0.5 s (control.idle_timeout_s); reconnect to go on");
    EXPECT_TRUE(idle->WaitClosed(20000));
  }
  EXPECT_EQ(server_->stats().clients_closed_idle, 2u);
  // The subscriber, older than both, is still served, and so is root.
  server_->Publish("state", {{"state", "idle"}});
  line = subscriber.NextLine();
  ASSERT_TRUE(line) << "the subscriber was closed";
  EXPECT_EQ(json::parse(*line), EventMessage("state", {{"state", "idle"}}));
  std::optional<json> reply = root.Ask(R"({"id":1,"cmd":"status"})");
  ASSERT_TRUE(reply) << "root was closed";
  EXPECT_EQ((*reply)["ok"], true);
  EXPECT_EQ(server_->stats().clients_connected, 2u);
}

// --- protocol details on the wire (issue #12 items 1 and 11) -------------------------------

TEST_F(ControlServerTest, ADuplicateKeyIsRefusedAndRunsNothing) {
  StartServer();
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  std::optional<json> reply = client.Ask(R"({"id":1,"cmd":"status","cmd":"reset"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ(ErrorCode(*reply), "invalid_json");
  EXPECT_EQ((*reply)["id"], 1);
  EXPECT_NE((*reply)["error"]["message"].get<std::string>().find("duplicate key \"cmd\""),
            std::string::npos)
      << reply->dump();
  EXPECT_EQ(handler_calls_.load(), 0);
}

TEST_F(ControlServerTest, ABigIntegerIdIsEchoedDigitForDigit) {
  StartServer();
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  for (const std::string id :
       {"18446744073709551615", "-9223372036854775808", "123456789012345678901234567890"}) {
    for (const std::string cmd : {"status", "subscribe", "reset", "frobnicate"}) {
      SCOPED_TRACE(id + " " + cmd);
      ASSERT_TRUE(client.Send("{\"id\": " + id + ", \"cmd\":\"" + cmd + "\"}\n"));
      std::optional<std::string> line = client.ReadLine();
      ASSERT_TRUE(line);
      EXPECT_EQ(line->substr(0, 6 + id.size() + 1), "{\"id\":" + id + ",") << *line;
    }
  }
}

TEST_F(ControlServerTest, AnEventWithReservedKeysReachesSubscribersAsAnErrorNotAnAbort) {
  StartServer();
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  ASSERT_TRUE(client.Ask(R"({"id":1,"cmd":"subscribe"})"));
  server_->Publish("status", {{"ok", true}, {"state", "failed"}});
  std::optional<json> event = client.ReadJson();
  ASSERT_TRUE(event);
  EXPECT_EQ((*event)["event"], "status");
  EXPECT_FALSE(event->contains("ok"));
  EXPECT_EQ((*event)["error"]["code"], "internal");
  std::optional<json> reply = client.Ask(R"({"id":2,"cmd":"status"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["ok"], true);
}

// A handler whose data carries a reserved key (the service's status in state failed did)
// gets an internal error back to the client, and the server goes on.
TEST_F(ControlServerTest, AReplyWithReservedKeysIsAnInternalErrorNotAnAbort) {
  std::string error;
  server_ = ControlServer::Start(
      Options(),
      [](const ControlRequest& request, const PeerCredentials&) {
        return OkReply(request.id, {{"state", "failed"}, {"error", "view 50 does not exist"}});
      },
      &error);
  ASSERT_NE(server_, nullptr) << error;
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  for (int i = 0; i < 2; ++i) {
    std::optional<json> reply = client.Ask(R"({"id":7,"cmd":"status"})");
    ASSERT_TRUE(reply);
    EXPECT_EQ((*reply)["id"], 7);
    EXPECT_EQ(ErrorCode(*reply), "internal");
    EXPECT_NE((*reply)["error"]["message"].get<std::string>().find("reserved key \"error\""),
              std::string::npos)
        << reply->dump();
  }
}

// --- load ---------------------------------------------------------------------------------

TEST_F(ControlServerTest, FiftyConcurrentClientsAllGetTheirOwnReplies) {
  StartServer();
  constexpr int kClients = 50, kRequests = 20;
  std::atomic<int> good{0}, bad{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < kClients; ++t) {
    threads.emplace_back([&, t] {
      RawClient client;
      if (!client.ConnectGreeted(path_)) {
        ++bad;
        return;
      }
      for (int r = 0; r < kRequests; ++r) {
        const std::string id = std::to_string(t) + "/" + std::to_string(r);
        std::optional<json> reply = client.Ask("{\"id\":\"" + id + "\",\"cmd\":\"" +
                                               (r % 2 ? "get_result" : "status") + "\"}");
        if (reply && (*reply)["id"] == id && (*reply)["ok"] == true) {
          ++good;
        } else {
          ++bad;
        }
      }
    });
  }
  for (auto& t : threads) t.join();
  EXPECT_EQ(bad.load(), 0);
  EXPECT_EQ(good.load(), kClients * kRequests);
  EXPECT_EQ(handler_calls_.load(), kClients * kRequests);
  EXPECT_TRUE(WaitFor([&] { return server_->stats().clients_connected == 0; }));
  const ControlServer::Stats stats = server_->stats();
  EXPECT_EQ(stats.clients_accepted, static_cast<uint64_t>(kClients));
  EXPECT_EQ(stats.clients_refused, 0u);
  EXPECT_EQ(stats.requests_handled, static_cast<uint64_t>(kClients * kRequests));
}

TEST_F(ControlServerTest, SequentialStatusRoundTrips) {
  StartServer();
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  constexpr int kRounds = 2000;
  std::vector<double> us;
  us.reserve(kRounds);
  for (int i = 0; i < kRounds; ++i) {
    const auto t0 = Clock::now();
    std::optional<json> reply = client.Ask("{\"id\":" + std::to_string(i) + ",\"cmd\":\"status\"}");
    us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
    ASSERT_TRUE(reply);
    ASSERT_EQ((*reply)["id"], i);
  }
  std::sort(us.begin(), us.end());
  // A figure for the record, not an assertion (bench/ holds the real benchmark).
  std::printf("status round trip over the socket: p50 %.1f us, p99 %.1f us (%d requests)\n",
              us[kRounds / 2], us[kRounds * 99 / 100], kRounds);
}

TEST_F(ControlServerTest, AClientThatPipelinesWithoutReadingIsThrottledNotDropped) {
  ControlServerOptions options = Options();
  options.max_queued_bytes_per_client = 16 * 1024;
  StartServer(options);
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  constexpr int kRequests = 20000;
  std::thread writer([&] {
    std::string chunk;
    for (int i = 0; i < kRequests; ++i) {
      chunk += "{\"id\":" + std::to_string(i) + ",\"cmd\":\"status\"}\n";
      if (chunk.size() > 8192 || i + 1 == kRequests) {
        if (!client.Send(chunk)) return;
        chunk.clear();
      }
    }
    client.ShutdownWrite();
  });
  // Let the writer run ahead (its requests wait in the socket) before reading anything.
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  int next = 0;
  while (std::optional<json> reply = client.ReadJson()) {
    if ((*reply)["id"] != next) {
      ADD_FAILURE() << "reply " << next << " is " << reply->dump();
      break;
    }
    ++next;
  }
  ::shutdown(client.fd(), SHUT_RDWR);  // unblocks the writer if the loop ended early
  writer.join();
  EXPECT_EQ(next, kRequests);
  const ControlServer::Stats stats = server_->stats();
  EXPECT_EQ(stats.requests_handled, static_cast<uint64_t>(kRequests));
  EXPECT_EQ(stats.subscribers_dropped_slow, 0u);
}

TEST_F(ControlServerTest, MoreThanMaxClientsAreToldAndClosed) {
  ControlServerOptions options = Options();
  options.max_clients = 2;
  options.reserved_privileged = 0;
  StartServer(options);
  RawClient a, b, c;
  ASSERT_TRUE(a.ConnectGreeted(path_));
  ASSERT_TRUE(b.ConnectGreeted(path_));
  ASSERT_TRUE(c.Connect(path_));
  std::optional<json> refusal = c.ReadJson();
  ASSERT_TRUE(refusal);
  EXPECT_EQ((*refusal)["ok"], false);
  EXPECT_NE((*refusal)["error"]["message"].get<std::string>().find("at most 2"), std::string::npos)
      << refusal->dump();
  EXPECT_TRUE(c.WaitClosed());
  std::optional<json> reply = a.Ask(R"({"id":1,"cmd":"status"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["ok"], true);
  a.Close();
  ASSERT_TRUE(WaitFor([&] { return server_->stats().clients_connected == 1; }));
  ASSERT_TRUE(c.ConnectGreeted(path_));
  const ControlServer::Stats stats = server_->stats();
  EXPECT_EQ(stats.clients_refused, 1u);
  EXPECT_EQ(stats.clients_accepted, 3u);
}

// --- events -------------------------------------------------------------------------------

TEST_F(ControlServerTest, EventsGoOnlyToSubscribersOfTheirKind) {
  StartServer();
  RawClient plain, states, all;
  ASSERT_TRUE(plain.ConnectGreeted(path_));
  ASSERT_TRUE(states.ConnectGreeted(path_));
  ASSERT_TRUE(all.ConnectGreeted(path_));
  std::optional<json> reply = states.Ask(R"({"id":"s","cmd":"subscribe","events":["state"]})");
  ASSERT_TRUE(reply);
  EXPECT_EQ(*reply, OkReply("s", {{"events", {"state"}}}));
  reply = all.Ask(R"({"id":"a","cmd":"subscribe"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ(*reply, OkReply("a", {{"events", ControlEventKinds()}}));
  EXPECT_EQ(server_->num_subscribers(), 2u);
  EXPECT_EQ(handler_calls_.load(), 0);  // subscribe is the server's own

  server_->Publish("progress", {{"iteration", 1}});
  server_->Publish("state", {{"state", "capturing"}});

  std::optional<json> event = all.ReadJson();
  ASSERT_TRUE(event);
  EXPECT_EQ(*event, EventMessage("progress", {{"iteration", 1}}));
  EXPECT_FALSE(event->contains("ok"));
  event = all.ReadJson();
  ASSERT_TRUE(event);
  EXPECT_EQ(*event, EventMessage("state", {{"state", "capturing"}}));
  EXPECT_FALSE(event->contains("ok"));

  event = states.ReadJson();
  ASSERT_TRUE(event);
  EXPECT_EQ(*event, EventMessage("state", {{"state", "capturing"}}));
  // Nothing else queued before a reply: the progress event was filtered out...
  reply = states.Ask(R"({"id":"s2","cmd":"status"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], "s2");
  // ...and the plain client got no event at all.
  reply = plain.Ask(R"({"id":"p","cmd":"status"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], "p");
  EXPECT_EQ((*reply)["ok"], true);

  // Re-subscribing replaces the filter.
  reply = states.Ask(R"({"id":"s3","cmd":"subscribe","events":["progress"]})");
  ASSERT_TRUE(reply);
  EXPECT_EQ(server_->num_subscribers(), 2u);
  server_->Publish("state", {{"state", "idle"}});
  server_->Publish("progress", {{"iteration", 2}});
  event = states.ReadJson();
  ASSERT_TRUE(event);
  EXPECT_EQ(*event, EventMessage("progress", {{"iteration", 2}}));

  const ControlServer::Stats stats = server_->stats();
  EXPECT_EQ(stats.events_published, 4u);
  EXPECT_EQ(stats.events_queued, 6u);  // all: 4, states: 1 + 1
  EXPECT_EQ(stats.subscribers, 2u);
  all.Close();
  EXPECT_TRUE(WaitFor([&] { return server_->num_subscribers() == 1; }));
}

TEST_F(ControlServerTest, TheHandlerMayPublish) {
  // What the daemon does: a command changes the state, and the change is published.
  std::atomic<ControlServer*> server{nullptr};
  std::string error;
  server_ = ControlServer::Start(
      Options(),
      [&](const ControlRequest& request, const PeerCredentials&) {
        if (request.command == ControlCommand::kStartCapture) {
          server.load()->Publish("state", {{"state", "capturing"}});
        }
        return OkReply(request.id, {{"state", "capturing"}});
      },
      &error);
  ASSERT_NE(server_, nullptr) << error;
  server = server_.get();
  RawClient watcher, actor;
  ASSERT_TRUE(watcher.ConnectGreeted(path_));
  ASSERT_TRUE(actor.ConnectGreeted(path_));
  ASSERT_TRUE(watcher.Ask(R"({"id":1,"cmd":"subscribe","events":["state"]})"));
  ASSERT_TRUE(actor.Ask(R"({"id":1,"cmd":"subscribe"})"));
  ASSERT_TRUE(actor.Send(std::string(R"({"id":2,"cmd":"start_capture"})") + "\n"));
  std::optional<json> event = actor.ReadJson();
  ASSERT_TRUE(event);
  EXPECT_EQ(*event, EventMessage("state", {{"state", "capturing"}}));
  std::optional<json> reply = actor.ReadJson();
  ASSERT_TRUE(reply);
  EXPECT_EQ(*reply, OkReply(2, {{"state", "capturing"}}));
  event = watcher.ReadJson();
  ASSERT_TRUE(event);
  EXPECT_EQ((*event)["state"], "capturing");

  const json stats = server_->stats();
  EXPECT_EQ(stats["events_published"], 1);
  EXPECT_EQ(stats["events_queued"], 2);
  EXPECT_EQ(stats["subscribers"], 2);
  EXPECT_EQ(stats["handler_calls"], 1);
}

TEST_F(ControlServerTest, ASubscriberThatNeverReadsIsDroppedWithoutSlowingAnyone) {
  StartServer();  // default bound: 1 MiB per client
  RawClient dead, reader;
  ASSERT_TRUE(dead.ConnectGreeted(path_));
  ASSERT_TRUE(reader.ConnectGreeted(path_));
  ASSERT_TRUE(dead.Ask(R"({"id":1,"cmd":"subscribe"})"));
  ASSERT_TRUE(reader.Ask(R"({"id":2,"cmd":"subscribe","events":["progress"]})"));

  constexpr int kEvents = 20000;
  std::atomic<int> received{0};
  std::atomic<bool> in_order{true};
  std::thread reading([&] {
    while (received.load() < kEvents) {
      std::optional<json> event = reader.ReadJson();
      if (!event) break;
      if ((*event)["event"] != "progress" || (*event)["seq"] != received.load() ||
          event->contains("ok")) {
        in_order = false;
      }
      ++received;
    }
  });
  const std::string pad(1000, 'p');
  Clock::duration publish_time{};
  for (int i = 0; i < kEvents; ++i) {
    // The reading subscriber is never more than 200 events (about 200 KB) behind, so only
    // the dead one can reach the 1 MiB bound. Waiting here is the test's pacing, not timed.
    if (!WaitFor([&] { return i - received.load() < 200; }, 10000)) {
      ADD_FAILURE() << "the reading subscriber stalled at " << received.load();
      break;
    }
    const auto t0 = Clock::now();
    server_->Publish("progress", {{"seq", i}, {"pad", pad}});
    publish_time += Clock::now() - t0;
  }
  reading.join();
  std::printf(
      "Publish: %d events of ~1 KB to 2 subscribers (one never reading): %.1f ms in "
      "Publish, %.2f us per event\n",
      kEvents, std::chrono::duration<double, std::milli>(publish_time).count(),
      std::chrono::duration<double, std::micro>(publish_time).count() / kEvents);
  EXPECT_EQ(received.load(), kEvents);
  EXPECT_TRUE(in_order.load());

  const ControlServer::Stats stats = server_->stats();
  EXPECT_EQ(stats.subscribers_dropped_slow, 1u);
  EXPECT_EQ(stats.events_published, static_cast<uint64_t>(kEvents));
  EXPECT_EQ(server_->num_subscribers(), 1u);
  // The dead subscriber's connection ends after what the socket already held: a prefix of the
  // events, in order.
  int seen = 0;
  while (std::optional<json> event = dead.ReadJson()) {
    ASSERT_EQ((*event)["seq"], seen);
    ++seen;
  }
  EXPECT_GT(seen, 0);
  EXPECT_LT(seen, kEvents);
  // The server goes on.
  std::optional<json> reply = reader.Ask(R"({"id":"after","cmd":"status"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], "after");
  EXPECT_EQ((*reply)["ok"], true);
}

TEST_F(ControlServerTest, PublishFromManyThreadsWhileClientsComeAndGo) {
  ControlServerOptions options = Options();
  // Paced publishers and a large bound: this is about races, not about dropping readers.
  options.max_queued_bytes_per_client = 16 << 20;
  StartServer(options);
  std::atomic<bool> stop{false};
  std::vector<std::thread> publishers;
  for (int t = 0; t < 3; ++t) {
    publishers.emplace_back([&] {
      while (!stop.load()) {
        server_->Publish("state", {{"state", "idle"}});
        std::this_thread::sleep_for(std::chrono::microseconds(100));
      }
    });
  }
  for (int round = 0; round < 30; ++round) {
    RawClient client;
    ASSERT_TRUE(client.ConnectGreeted(path_));
    std::optional<json> reply = client.Ask(R"({"id":1,"cmd":"subscribe","events":["state"]})");
    ASSERT_TRUE(reply);
    // Events may come before the next reply; skip them to find it.
    ASSERT_TRUE(client.Send(std::string(R"({"id":2,"cmd":"status"})") + "\n"));
    bool answered = false;
    while (std::optional<json> line = client.ReadJson()) {
      if (line->contains("event")) {
        EXPECT_EQ((*line)["event"], "state");
        continue;
      }
      EXPECT_EQ((*line)["id"], 2);
      answered = true;
      break;
    }
    EXPECT_TRUE(answered);
  }
  stop = true;
  for (auto& t : publishers) t.join();
  EXPECT_EQ(server_->stats().subscribers_dropped_slow, 0u);
  EXPECT_TRUE(WaitFor([&] { return server_->num_subscribers() == 0; }));
}

// --- the socket file ----------------------------------------------------------------------

TEST_F(ControlServerTest, SocketFileHasTheModeAndStopUnlinksIt) {
  const mode_t old_umask = ::umask(022);  // 0660 must not depend on the caller's umask
  StartServer();
  ::umask(old_umask);
  struct stat st;
  ASSERT_EQ(::lstat(path_.c_str(), &st), 0);
  EXPECT_TRUE(S_ISSOCK(st.st_mode));
  EXPECT_EQ(st.st_mode & 07777, 0660u);
  EXPECT_EQ(server_->socket_path(), path_);
  server_->Stop();
  EXPECT_NE(::lstat(path_.c_str(), &st), 0);
  server_->Stop();  // idempotent

  ControlServerOptions options = Options();
  options.socket_mode = 0600;
  StartServer(options);
  ASSERT_EQ(::lstat(path_.c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 07777, 0600u);
}

TEST_F(ControlServerTest, AStaleSocketFileIsReplaced) {
  {
    // A socket bound and closed without unlink: what a crashed daemon leaves.
    const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
    const sockaddr_un addr = Address(path_);
    ASSERT_EQ(::bind(fd, reinterpret_cast<const sockaddr*>(&addr), sizeof(addr)), 0);
    ::close(fd);
  }
  struct stat st;
  ASSERT_EQ(::lstat(path_.c_str(), &st), 0);
  StartServer();
  RawClient client;
  EXPECT_TRUE(client.ConnectGreeted(path_));
}

TEST_F(ControlServerTest, SomethingElseAtThePathIsRefusedAndLeftInPlace) {
  { std::ofstream(path_) << "keep me"; }
  std::string error;
  EXPECT_EQ(ControlServer::Start(Options(), FakeHandler(), &error), nullptr);
  EXPECT_NE(error.find(path_), std::string::npos) << error;
  EXPECT_NE(error.find("regular file"), std::string::npos) << error;
  std::ifstream in(path_);
  std::string content((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  EXPECT_EQ(content, "keep me");
  ::unlink(path_.c_str());

  ASSERT_EQ(::mkdir(path_.c_str(), 0700), 0);
  EXPECT_EQ(ControlServer::Start(Options(), FakeHandler(), &error), nullptr);
  EXPECT_NE(error.find("a directory"), std::string::npos) << error;
  struct stat st;
  EXPECT_EQ(::lstat(path_.c_str(), &st), 0);
  ::rmdir(path_.c_str());
}

TEST_F(ControlServerTest, ASecondServerOnTheSamePathIsRefused) {
  StartServer();
  std::string error;
  EXPECT_EQ(ControlServer::Start(Options(), FakeHandler(), &error), nullptr);
  EXPECT_EQ(error, "another daemon is listening on " + path_);
  RawClient client;  // the first one still serves, from the same file
  EXPECT_TRUE(client.ConnectGreeted(path_));
}

TEST_F(ControlServerTest, StopLeavesAFileThatIsNoLongerItsOwn) {
  StartServer();
  ASSERT_EQ(::unlink(path_.c_str()), 0);
  { std::ofstream(path_) << "someone else's"; }
  server_->Stop();
  struct stat st;
  ASSERT_EQ(::lstat(path_.c_str(), &st), 0);
  EXPECT_TRUE(S_ISREG(st.st_mode));
}

TEST_F(ControlServerTest, BadOptionsAreRefusedWithTheirReason) {
  std::string error;
  ControlServerOptions options = Options();
  options.socket_path = "/tmp/" + std::string(120, 's') + ".sock";
  EXPECT_EQ(ControlServer::Start(options, FakeHandler(), &error), nullptr);
  EXPECT_NE(error.find("shorter than 108"), std::string::npos) << error;

  options = Options();
  options.socket_path = "/tmp/calibd-no-such-dir-" + std::to_string(::getpid()) + "/x.sock";
  EXPECT_EQ(ControlServer::Start(options, FakeHandler(), &error), nullptr);
  EXPECT_NE(error.find("No such file or directory"), std::string::npos) << error;
  EXPECT_NE(error.find(options.socket_path), std::string::npos) << error;

  options = Options();
  options.socket_path.clear();
  EXPECT_EQ(ControlServer::Start(options, FakeHandler(), &error), nullptr);
  EXPECT_NE(error.find("empty"), std::string::npos) << error;

  options = Options();
  options.max_clients = 0;
  EXPECT_EQ(ControlServer::Start(options, FakeHandler(), &error), nullptr);
  EXPECT_NE(error.find("max_clients"), std::string::npos) << error;

  // Every violation at once.
  options = Options();
  options.max_clients = 4;
  options.reserved_privileged = 4;
  options.max_clients_per_uid = 0;
  options.idle_timeout_s = -1;
  EXPECT_EQ(ControlServer::Start(options, FakeHandler(), &error), nullptr);
  EXPECT_EQ(error,
            "control server: max_clients_per_uid = 0: must be >= 1; reserved_privileged = 4: "
            "must be < max_clients (4), or no unprivileged peer could ever connect; "
            "idle_timeout_s = -1: must be in [0, 86400] (0 = never)");

  options = Options();
  options.socket_mode = 04660;
  EXPECT_EQ(ControlServer::Start(options, FakeHandler(), &error), nullptr);
  EXPECT_NE(error.find("socket_mode = 4660"), std::string::npos) << error;

  EXPECT_EQ(ControlServer::Start(Options(), nullptr, &error), nullptr);
  EXPECT_NE(error.find("handler"), std::string::npos) << error;
  struct stat st;
  EXPECT_NE(::lstat(path_.c_str(), &st), 0);  // nothing left behind
}

TEST_F(ControlServerTest, AnInheritedListeningSocketIsServedAndNeverUnlinked) {
  const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  ASSERT_GE(fd, 0);
  const sockaddr_un addr = Address(path_);
  ASSERT_EQ(::bind(fd, reinterpret_cast<const sockaddr*>(&addr), sizeof(addr)), 0);

  // Not listening yet: refused, and the descriptor stays the caller's.
  ControlServerOptions options = Options();
  options.socket_path.clear();
  options.listen_fd = fd;
  std::string error;
  EXPECT_EQ(ControlServer::Start(options, FakeHandler(), &error), nullptr);
  EXPECT_NE(error.find("not a listening Unix stream socket"), std::string::npos) << error;
  EXPECT_NE(::fcntl(fd, F_GETFD), -1);

  ASSERT_EQ(::listen(fd, 16), 0);
  StartServer(options);
  EXPECT_EQ(server_->socket_path(), path_);  // read from the socket
  RawClient client;
  ASSERT_TRUE(client.ConnectGreeted(path_));
  std::optional<json> reply = client.Ask(R"({"id":1,"cmd":"status"})");
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["ok"], true);
  server_->Stop();
  struct stat st;
  EXPECT_EQ(::lstat(path_.c_str(), &st), 0);  // still there: systemd owns it
  EXPECT_TRUE(S_ISSOCK(st.st_mode));
}

}  // namespace
}  // namespace calibd

namespace calibd {
namespace {

// An AsyncHandler that answers `save` later (the test gives the reply through the kept
// Responder, from its own thread) and everything else at once.
struct DeferredSaves {
  std::mutex mu;
  std::vector<ControlServer::Responder> held;
  std::vector<ControlRequest> requests;
  ControlServer::AsyncHandler Handler() {
    return [this](const ControlRequest& request, const PeerCredentials&,
                  ControlServer::Responder respond) {
      if (request.command == ControlCommand::kSave) {
        std::lock_guard lock(mu);
        held.push_back(respond);
        requests.push_back(request);
        return;
      }
      respond(OkReply(request.id, {{"cmd", ControlCommandName(request.command)}}));
    };
  }
  size_t NumHeld() {
    std::lock_guard lock(mu);
    return held.size();
  }
};

TEST_F(ControlServerTest, ADeferredReplyLetsOtherClientsBeServedAndKeepsRequestOrder) {
  DeferredSaves saves;
  std::string error;
  server_ = ControlServer::StartAsync(Options(), saves.Handler(), &error);
  ASSERT_NE(server_, nullptr) << error;
  RawClient a, b;
  ASSERT_TRUE(a.ConnectGreeted(path_));
  ASSERT_TRUE(b.ConnectGreeted(path_));
  // A's save is held; its status, sent in the same write, waits behind it.
  ASSERT_TRUE(a.Send("{\"id\":1,\"cmd\":\"save\"}\n{\"id\":2,\"cmd\":\"status\"}\n"));
  ASSERT_TRUE(WaitFor([&] { return saves.NumHeld() == 1; }));
  // Another client is served while the save is outstanding.
  ASSERT_TRUE(b.Send("{\"id\":7,\"cmd\":\"status\"}\n"));
  std::optional<json> reply = b.ReadJson();
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], 7);
  EXPECT_EQ((*reply)["cmd"], "status");
  EXPECT_EQ(saves.NumHeld(), 1u);  // still outstanding
  // The reply comes from another thread; then A's status, in request order.
  std::thread([&] {
    std::lock_guard lock(saves.mu);
    saves.held[0](OkReply(saves.requests[0].id, {{"cmd", "save"}, {"late", true}}));
  }).join();
  reply = a.ReadJson();
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], 1);
  EXPECT_EQ((*reply)["late"], true);
  reply = a.ReadJson();
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], 2);
  EXPECT_EQ((*reply)["cmd"], "status");
  EXPECT_EQ(server_->stats().handler_calls, 3u);
}

TEST_F(ControlServerTest,
       ADroppedResponderIsAnsweredWithAnInternalErrorAndOnlyTheFirstReplyCounts) {
  DeferredSaves saves;
  std::string error;
  server_ = ControlServer::StartAsync(Options(), saves.Handler(), &error);
  ASSERT_NE(server_, nullptr) << error;
  RawClient a;
  ASSERT_TRUE(a.ConnectGreeted(path_));
  ASSERT_TRUE(a.Send("{\"id\":1,\"cmd\":\"save\"}\n"));
  ASSERT_TRUE(WaitFor([&] { return saves.NumHeld() == 1; }));
  {
    std::lock_guard lock(saves.mu);
    saves.held.clear();  // the handler forgets the request
  }
  std::optional<json> reply = a.ReadJson();
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], 1);
  EXPECT_EQ((*reply)["ok"], false);
  EXPECT_EQ((*reply)["error"]["code"], "internal");
  EXPECT_NE((*reply)["error"]["message"].get<std::string>().find("save"), std::string::npos);

  ASSERT_TRUE(a.Send("{\"id\":2,\"cmd\":\"save\"}\n"));
  ASSERT_TRUE(WaitFor([&] { return saves.NumHeld() == 1; }));
  {
    std::lock_guard lock(saves.mu);
    saves.held[0](OkReply(2, {{"n", 1}}));
    saves.held[0](OkReply(2, {{"n", 2}}));  // ignored
  }
  ASSERT_TRUE(a.Send("{\"id\":3,\"cmd\":\"status\"}\n"));
  reply = a.ReadJson();
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["n"], 1);
  reply = a.ReadJson();
  ASSERT_TRUE(reply);
  EXPECT_EQ((*reply)["id"], 3);
}

TEST_F(ControlServerTest, AReplyGivenAfterTheServerStoppedDoesNothing) {
  DeferredSaves saves;
  std::string error;
  server_ = ControlServer::StartAsync(Options(), saves.Handler(), &error);
  ASSERT_NE(server_, nullptr) << error;
  RawClient a;
  ASSERT_TRUE(a.ConnectGreeted(path_));
  ASSERT_TRUE(a.Send("{\"id\":1,\"cmd\":\"save\"}\n"));
  ASSERT_TRUE(WaitFor([&] { return saves.NumHeld() == 1; }));
  server_.reset();
  std::lock_guard lock(saves.mu);
  saves.held[0](OkReply(1, json::object()));  // no crash, no effect
  saves.held.clear();                         // nor when the last copy goes
}

}  // namespace
}  // namespace calibd
