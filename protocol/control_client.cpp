#include "protocol/control_client.h"

#include <fcntl.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <thread>

namespace calibd {
namespace {

using json = nlohmann::json;
using Clock = std::chrono::steady_clock;

// Milliseconds left until `deadline` for poll(), rounded up so a wait never ends just before
// its deadline and spins; 0 once it has passed.
int RemainingMs(Clock::time_point deadline) {
  const auto left = deadline - Clock::now();
  if (left <= Clock::duration::zero()) return 0;
  const auto ms = std::chrono::ceil<std::chrono::milliseconds>(left).count();
  return ms > 1000 * 1000 ? 1000 * 1000 : static_cast<int>(ms);
}

std::string Errno(int err) { return std::strerror(err); }

// What the daemon sent, quoted in an error: at most 64 bytes of it, printable ASCII as is and
// every other byte as \xNN, so that no control sequence reaches the operator's terminal.
std::string Excerpt(const std::string& line) {
  std::string out;
  for (size_t i = 0; i < line.size() && i < 64; ++i) {
    const unsigned char c = static_cast<unsigned char>(line[i]);
    if (c >= 0x20 && c < 0x7f && c != '\\') {
      out.push_back(static_cast<char>(c));
    } else {
      char escaped[8];
      std::snprintf(escaped, sizeof(escaped), "\\x%02X", c);
      out += escaped;
    }
  }
  if (line.size() > 64) out += "...";
  return out;
}

std::string ConnectError(const std::string& path, int err) {
  switch (err) {
    case ENOENT:
      return "no daemon socket at " + path + " (is calibd running?)";
    case EACCES:
    case EPERM:
      return "permission denied on " + path + " (are you in the calibd group?)";
    case ECONNREFUSED:
      return "nobody listening on " + path + " (connection refused; is calibd running?)";
    case ENOTSOCK:
      return path + " is not a socket";
    default:
      return "cannot connect to " + path + ": " + Errno(err);
  }
}

// The string at `key` of `object`, or `fallback` when it is absent or not a string (what a
// peer sends is never trusted to have the right types: json::value() would throw).
std::string StringAt(const json& object, const char* key, const std::string& fallback) {
  const auto it = object.find(key);
  return it != object.end() && it->is_string() ? it->get<std::string>() : fallback;
}

// Checks the greeting; empty when it is calibd's current protocol.
std::string CheckGreeting(const std::string& path, const json& greeting, const std::string& line) {
  // A daemon serving too many clients answers an error reply instead of greeting.
  const auto ok = greeting.find("ok");
  const auto refusal = greeting.find("error");
  if (ok != greeting.end() && *ok == false && refusal != greeting.end() && refusal->is_object()) {
    return "the daemon at " + path + " refused the connection: " + StringAt(*refusal, "code", "?") +
           ": " + StringAt(*refusal, "message", "?");
  }
  const auto event = greeting.find("event");
  const auto protocol = greeting.find("protocol");
  if (event == greeting.end() || *event != "hello" || protocol == greeting.end() ||
      *protocol != "calibd.control") {
    return "the server at " + path + " is not a calibd control socket (greeting: " + Excerpt(line) +
           ")";
  }
  const auto version = greeting.find("protocol_version");
  if (version == greeting.end() || !version->is_number_integer()) {
    return "the daemon at " + path + " sent no integer protocol_version in its greeting";
  }
  if (*version != kControlProtocolVersion) {
    return "the daemon at " + path + " speaks calibd.control protocol version " + version->dump() +
           ", this client speaks version " + std::to_string(kControlProtocolVersion) +
           " (install matching calibd and calibctl)";
  }
  return "";
}

}  // namespace

ControlClient::ControlClient(int fd, std::string socket_path)
    : fd_(fd), socket_path_(std::move(socket_path)), reader_(kMaxIncomingLineBytes) {}

ControlClient::~ControlClient() {
  if (fd_ >= 0) ::close(fd_);
}

std::unique_ptr<ControlClient> ControlClient::Connect(const std::string& socket_path,
                                                      std::chrono::milliseconds timeout,
                                                      std::string* error) {
  error->clear();
  const auto deadline = Clock::now() + timeout;
  sockaddr_un address{};
  address.sun_family = AF_UNIX;
  if (socket_path.empty()) {
    *error = "empty socket path";
    return nullptr;
  }
  if (socket_path.size() >= sizeof(address.sun_path)) {
    *error = "socket path " + socket_path + " is " + std::to_string(socket_path.size()) +
             " bytes long, a Unix socket path has at most " +
             std::to_string(sizeof(address.sun_path) - 1);
    return nullptr;
  }
  std::memcpy(address.sun_path, socket_path.data(), socket_path.size());

  const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
  if (fd < 0) {
    *error = "cannot create a Unix socket: " + Errno(errno);
    return nullptr;
  }
  std::unique_ptr<ControlClient> client(new ControlClient(fd, socket_path));
  // A non-blocking connect on a Unix socket either completes at once or fails with EAGAIN
  // when the listener's backlog is full (the daemon is not accepting right now): retry until
  // the deadline rather than block without bound.
  while (::connect(fd, reinterpret_cast<const sockaddr*>(&address), sizeof(address)) != 0) {
    const int err = errno;
    if (err == EINTR) continue;
    if (err == EAGAIN && Clock::now() < deadline) {
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
      continue;
    }
    *error = err == EAGAIN ? "timed out connecting to " + socket_path +
                                 " (the daemon's listen backlog is full)"
                           : ConnectError(socket_path, err);
    return nullptr;
  }

  json greeting;
  std::string greeting_line;
  switch (client->ReadMessage(deadline, &greeting, error, &greeting_line)) {
    case ReadResult::kMessage:
      break;
    case ReadResult::kTimeout:
      *error = "no greeting from " + socket_path + " within " + std::to_string(timeout.count()) +
               " ms (is it a calibd control socket?)";
      return nullptr;
    case ReadResult::kError:
      *error = "while waiting for the greeting: " + *error;
      return nullptr;
  }
  *error = CheckGreeting(socket_path, greeting, greeting_line);
  if (!error->empty()) return nullptr;
  client->greeting_ = std::move(greeting);
  return client;
}

void ControlClient::Break(const std::string& reason) {
  if (broken_.empty()) broken_ = reason;
}

bool ControlClient::WriteAll(const std::string& bytes, Clock::time_point deadline,
                             std::string* error) {
  size_t written = 0;
  while (written < bytes.size()) {
    // MSG_NOSIGNAL: a daemon gone away is an error value here, not a SIGPIPE killing the
    // client.
    const ssize_t n =
        ::send(fd_, bytes.data() + written, bytes.size() - written, MSG_NOSIGNAL | MSG_DONTWAIT);
    if (n > 0) {
      written += static_cast<size_t>(n);
      continue;
    }
    const int err = errno;
    if (n < 0 && err == EINTR) continue;
    if (n < 0 && (err == EAGAIN || err == EWOULDBLOCK)) {
      pollfd p{fd_, POLLOUT, 0};
      const int ready = ::poll(&p, 1, RemainingMs(deadline));
      if (ready < 0 && errno != EINTR) {
        Break("poll failed on " + socket_path_ + ": " + Errno(errno));
        *error = broken_;
        return false;
      }
      if (ready == 0 && Clock::now() >= deadline) {
        if (written > 0) {
          // Half a line is on the wire: whatever we send next would be glued to it.
          Break("the connection to " + socket_path_ +
                " is unusable: a request timed out half-written");
        }
        *error = "timed out sending a request to " + socket_path_ + " (the daemon is not reading)";
        return false;
      }
      continue;
    }
    Break(err == EPIPE || err == ECONNRESET
              ? "the daemon closed the connection (" + socket_path_ + ")"
              : "cannot send to " + socket_path_ + ": " + Errno(err));
    *error = broken_;
    return false;
  }
  return true;
}

ControlClient::ReadResult ControlClient::ReadMessage(Clock::time_point deadline, json* message,
                                                     std::string* error, std::string* line) {
  for (;;) {
    // Lines already received come first, even after the daemon closed the connection.
    LineReader::Item item;
    while (reader_.Next(&item)) {
      if (item.kind == LineReader::Kind::kTooLong) {
        *error = "the daemon at " + socket_path_ + " sent a line longer than " +
                 std::to_string(kMaxIncomingLineBytes) + " bytes";
        return ReadResult::kError;
      }
      // Bounded before parsing: whoever reads the message may recurse into it (dump,
      // comparison, calibctl's formatting), and a peer could nest it millions deep.
      if (JsonNestingDepth(item.line, kMaxIncomingNestingDepth) > kMaxIncomingNestingDepth) {
        *error = "the daemon at " + socket_path_ + " sent a line nested deeper than " +
                 std::to_string(kMaxIncomingNestingDepth) + " levels: " + Excerpt(item.line);
        return ReadResult::kError;
      }
      json parsed;
      try {
        parsed = json::parse(item.line, nullptr, /*allow_exceptions=*/false);
      } catch (const json::exception&) {
        parsed = json(json::value_t::discarded);
      }
      if (!parsed.is_object()) {
        *error = "the daemon at " + socket_path_ +
                 " sent a line that is not a JSON object: " + Excerpt(item.line);
        return ReadResult::kError;
      }
      *message = std::move(parsed);
      if (line != nullptr) *line = std::move(item.line);
      return ReadResult::kMessage;
    }
    if (!broken_.empty()) {
      *error = broken_;
      return ReadResult::kError;
    }

    pollfd p{fd_, POLLIN, 0};
    const int ready = ::poll(&p, 1, RemainingMs(deadline));
    if (ready < 0) {
      if (errno == EINTR) continue;
      Break("poll failed on " + socket_path_ + ": " + Errno(errno));
      continue;
    }
    if (ready == 0) {
      if (Clock::now() >= deadline) return ReadResult::kTimeout;
      continue;
    }
    char buffer[64 * 1024];
    const ssize_t n = ::recv(fd_, buffer, sizeof(buffer), MSG_DONTWAIT);
    if (n > 0) {
      reader_.Append(std::string_view(buffer, static_cast<size_t>(n)));
    } else if (n == 0) {
      Break(reader_.partial_bytes() > 0
                ? "the daemon closed the connection (" + socket_path_ + ") in the middle of a line"
                : "the daemon closed the connection (" + socket_path_ + ")");
    } else if (errno != EINTR && errno != EAGAIN && errno != EWOULDBLOCK) {
      Break(errno == ECONNRESET ? "the daemon reset the connection (" + socket_path_ + ")"
                                : "cannot read from " + socket_path_ + ": " + Errno(errno));
    }
  }
}

std::optional<json> ControlClient::Call(json request, std::chrono::milliseconds timeout,
                                        std::string* error) {
  error->clear();
  const auto deadline = Clock::now() + timeout;
  if (!request.is_object()) {
    *error = std::string("a request must be a JSON object, got ") + request.type_name();
    return std::nullopt;
  }
  if (!broken_.empty()) {
    *error = broken_;
    return std::nullopt;
  }
  if (!request.contains("id") || request["id"].is_null()) request["id"] = next_id_++;
  const json id = request["id"];
  const std::string line = ToControlLine(request);
  if (line.size() - 1 > kMaxControlLineBytes) {
    *error = "the request is " + std::to_string(line.size() - 1) +
             " bytes long, the daemon accepts at most " + std::to_string(kMaxControlLineBytes);
    return std::nullopt;
  }
  if (!WriteAll(line, deadline, error)) return std::nullopt;

  for (;;) {
    json message;
    switch (ReadMessage(deadline, &message, error)) {
      case ReadResult::kMessage:
        break;
      case ReadResult::kTimeout:
        *error =
            "no reply from " + socket_path_ + " within " + std::to_string(timeout.count()) + " ms";
        return std::nullopt;
      case ReadResult::kError:
        return std::nullopt;
    }
    if (message.contains("event") && !message.contains("ok")) {
      events_.push_back(std::move(message));
      continue;
    }
    const auto reply_id = message.find("id");
    if (reply_id != message.end() && *reply_id == id) return message;
    const auto ok = message.find("ok");
    const bool unreadable_request =
        (reply_id == message.end() || reply_id->is_null()) && ok != message.end() && *ok == false;
    if (unreadable_request) return message;
    // A late reply to an earlier call that timed out: nobody waits for it any more.
  }
}

bool ControlClient::NextEvent(json* event, std::chrono::milliseconds timeout, std::string* error) {
  error->clear();
  const auto deadline = Clock::now() + timeout;
  for (;;) {
    if (!events_.empty()) {
      *event = std::move(events_.front());
      events_.pop_front();
      return true;
    }
    json message;
    switch (ReadMessage(deadline, &message, error)) {
      case ReadResult::kMessage:
        break;
      case ReadResult::kTimeout:
        error->clear();
        return false;
      case ReadResult::kError:
        return false;
    }
    if (message.contains("event") && !message.contains("ok")) events_.push_back(std::move(message));
  }
}

}  // namespace calibd
