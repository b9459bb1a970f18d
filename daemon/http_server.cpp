#include "daemon/http_server.h"

#include <arpa/inet.h>
#include <microhttpd.h>
#include <netinet/in.h>
#include <sys/random.h>
#include <sys/socket.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <charconv>
#include <chrono>
#include <condition_variable>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <mutex>
#include <optional>
#include <set>
#include <string_view>
#include <thread>
#include <vector>

#include <spdlog/spdlog.h>

namespace calibd {
namespace {

using nlohmann::json;

constexpr const char kApiPrefix[] = "/api/";

bool IsLoopback(const HttpListenAddress& a) {
  if (a.ipv6) return a.host == "::1";
  in_addr addr{};
  return ::inet_pton(AF_INET, a.host.c_str(), &addr) == 1 && (ntohl(addr.s_addr) >> 24) == 127;
}

// Equal strings, in time that depends on their lengths only.
bool SameToken(const std::string& a, const std::string& b) {
  unsigned char diff = a.size() == b.size() ? 0 : 1;
  const size_t n = std::min(a.size(), b.size());
  for (size_t i = 0; i < n; ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

unsigned HttpStatusOf(const json& reply) {
  if (reply.is_object() && reply.contains("ok") && reply["ok"] == true) return MHD_HTTP_OK;
  std::string code;
  if (reply.is_object() && reply.contains("error") && reply["error"].is_object() &&
      reply["error"].contains("code") && reply["error"]["code"].is_string()) {
    code = reply["error"]["code"].get<std::string>();
  }
  if (code == "permission_denied") return MHD_HTTP_FORBIDDEN;
  if (code == "unknown_cmd") return MHD_HTTP_NOT_FOUND;
  if (code == "invalid_state") return MHD_HTTP_CONFLICT;
  if (code == "line_too_long") return MHD_HTTP_CONTENT_TOO_LARGE;
  if (code == "internal" || code.empty()) return MHD_HTTP_INTERNAL_SERVER_ERROR;
  return MHD_HTTP_BAD_REQUEST;  // invalid_json, not_an_object, missing_cmd, bad_argument
}

json HttpError(ControlErrorCode code, const std::string& message) {
  return ErrorReply(nullptr, {code, message});
}

// One event subscriber: its unsent bytes, and whether its connection is suspended (waiting
// for events). The flag flips under `mu`; whoever flips it from true resumes the connection.
struct Subscriber {
  std::mutex mu;
  std::string pending;
  bool suspended = false;
  bool dropped = false;  // too slow: the stream ends with an error
  bool ending = false;   // the server stops: the stream ends
  MHD_Connection* connection = nullptr;
};

// One request on a connection, from its headers to its reply.
struct Exchange {
  std::string body;
  bool body_too_large = false;
  bool dispatched = false;
  // The deferred reply: set by the handler's Respond, from any thread.
  std::mutex mu;
  std::optional<json> reply;
  bool suspended = false;
  MHD_Connection* connection = nullptr;
  std::shared_ptr<Subscriber> subscriber;  // GET /api/events
};

}  // namespace

std::string RandomHex(size_t num_bytes, std::string* error) {
  std::vector<unsigned char> bytes(num_bytes);
  size_t got = 0;
  while (got < num_bytes) {
    const ssize_t n = ::getrandom(bytes.data() + got, num_bytes - got, 0);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      *error = std::string("getrandom: ") + std::strerror(errno);
      return "";
    }
    got += static_cast<size_t>(n);
  }
  static constexpr char kHex[] = "0123456789abcdef";
  std::string hex;
  for (const unsigned char b : bytes) {
    hex += kHex[b >> 4];
    hex += kHex[b & 15];
  }
  return hex;
}

bool ParseHttpListenAddress(const std::string& text, HttpListenAddress* address,
                            std::string* error) {
  HttpListenAddress a;
  std::string port;
  if (!text.empty() && text[0] == '[') {
    const size_t close = text.find(']');
    if (close == std::string::npos || close + 1 >= text.size() || text[close + 1] != ':') {
      *error = "'" + text.substr(0, 64) + "': must be [IPv6]:PORT";
      return false;
    }
    a.host = text.substr(1, close - 1);
    port = text.substr(close + 2);
    a.ipv6 = true;
    in6_addr addr{};
    if (::inet_pton(AF_INET6, a.host.c_str(), &addr) != 1) {
      *error =
          "'" + text.substr(0, 64) + "': '" + a.host.substr(0, 64) + "' is not an IPv6 address";
      return false;
    }
  } else {
    const size_t colon = text.rfind(':');
    if (colon == std::string::npos || text.find(':') != colon) {
      *error = "'" + text.substr(0, 64) + "': must be HOST:PORT (an IPv6 host in brackets)";
      return false;
    }
    a.host = text.substr(0, colon);
    port = text.substr(colon + 1);
    in_addr addr{};
    if (::inet_pton(AF_INET, a.host.c_str(), &addr) != 1) {
      *error = "'" + text.substr(0, 64) + "': '" + a.host.substr(0, 64) +
               "' is not an IPv4 address (names are not resolved)";
      return false;
    }
  }
  unsigned value = 0;
  const auto [end, ec] = std::from_chars(port.data(), port.data() + port.size(), value);
  if (port.empty() || ec != std::errc() || end != port.data() + port.size() || value > 65535) {
    *error =
        "'" + text.substr(0, 64) + "': port '" + port.substr(0, 16) + "' must be in [0, 65535]";
    return false;
  }
  a.port = static_cast<uint16_t>(value);
  a.loopback = IsLoopback(a);
  *address = a;
  return true;
}

std::vector<std::string> HttpServerOptions::Validate() const {
  std::vector<std::string> e;
  HttpListenAddress a;
  std::string why;
  if (!ParseHttpListenAddress(listen, &a, &why)) e.push_back("http.listen = " + why);
  if (token.size() < 16) e.push_back("http token: must be at least 16 characters");
  auto at_least = [&](const char* name, size_t v, size_t lo) {
    if (v < lo)
      e.push_back(std::string("http.") + name + " = " + std::to_string(v) +
                  ": must be >= " + std::to_string(lo));
  };
  at_least("max_connections", max_connections, 1);
  at_least("max_connections_per_address", max_connections_per_address, 1);
  at_least("max_subscribers", max_subscribers, 1);
  at_least("max_queued_event_bytes", max_queued_event_bytes, 1);
  if (connection_timeout_s < 1 || connection_timeout_s > 3600) {
    e.push_back("http.connection_timeout_s = " + std::to_string(connection_timeout_s) +
                ": must be in [1, 3600]");
  }
  if (connection_memory_bytes < 4096 || connection_memory_bytes > (size_t{1} << 20)) {
    e.push_back("http.connection_memory_bytes = " + std::to_string(connection_memory_bytes) +
                ": must be in [4096, 1048576]");
  }
  if (max_body_bytes < 2 || max_body_bytes > kMaxControlLineBytes) {
    e.push_back("http.max_body_bytes = " + std::to_string(max_body_bytes) + ": must be in [2, " +
                std::to_string(kMaxControlLineBytes) + "]");
  }
  if (!(keepalive_s > 0 && keepalive_s <= 3600)) {
    e.push_back("http.keepalive_s = " + std::to_string(keepalive_s) + ": must be in (0, 3600]");
  }
  return e;
}

struct HttpServer::Impl {
  HttpServerOptions options;
  Handler handler;
  MHD_Daemon* daemon = nullptr;
  uint16_t port = 0;
  std::string url;

  std::mutex mu;  // guards the sets, stats and stopping
  std::set<std::shared_ptr<Subscriber>> subscribers;
  std::set<std::shared_ptr<Exchange>> waiting;  // suspended, waiting for a deferred reply
  bool stopping = false;
  Stats stats;

  std::thread keepalive;
  std::condition_variable keepalive_cv;
  std::condition_variable completed_cv;  // a parked request or a stream has completed

  // Appends `bytes` to every subscriber; resumes those that were waiting.
  void Broadcast(const std::string& bytes) {
    std::vector<std::shared_ptr<Subscriber>> all;
    {
      std::lock_guard<std::mutex> lock(mu);
      all.assign(subscribers.begin(), subscribers.end());
    }
    for (const auto& s : all) {
      bool resume = false;
      {
        std::lock_guard<std::mutex> lock(s->mu);
        if (s->dropped || s->ending) continue;
        if (s->pending.size() + bytes.size() > options.max_queued_event_bytes) {
          s->dropped = true;
          s->pending.clear();
          std::lock_guard<std::mutex> g(mu);
          ++stats.subscribers_dropped_slow;
        } else {
          s->pending += bytes;
        }
        if (s->suspended) {
          s->suspended = false;
          resume = true;
        }
      }
      if (resume) MHD_resume_connection(s->connection);
    }
  }

  static ssize_t ReadEvents(void* cls, uint64_t, char* buf, size_t max) {
    auto* s = static_cast<Subscriber*>(cls);
    std::lock_guard<std::mutex> lock(s->mu);
    if (s->dropped) return MHD_CONTENT_READER_END_WITH_ERROR;
    if (!s->pending.empty()) {
      const size_t n = std::min(max, s->pending.size());
      std::memcpy(buf, s->pending.data(), n);
      s->pending.erase(0, n);
      return static_cast<ssize_t>(n);
    }
    if (s->ending) return MHD_CONTENT_READER_END_OF_STREAM;
    // Nothing to send: park the connection until Broadcast() has something (never busy-wait).
    s->suspended = true;
    MHD_suspend_connection(s->connection);
    return 0;
  }

  static void FreeEvents(void*) {}

  MHD_Result Queue(MHD_Connection* connection, unsigned status, const std::string& body,
                   const char* allow = nullptr, const char* content_type = "application/json") {
    MHD_Response* r = MHD_create_response_from_buffer(body.size(), const_cast<char*>(body.data()),
                                                      MHD_RESPMEM_MUST_COPY);
    if (r == nullptr) return MHD_NO;
    MHD_add_response_header(r, "Content-Type", content_type);
    MHD_add_response_header(r, "Cache-Control", "no-store");
    MHD_add_response_header(r, "X-Content-Type-Options", "nosniff");
    MHD_add_response_header(r, "Content-Security-Policy", "default-src 'none'");
    if (allow != nullptr) MHD_add_response_header(r, "Allow", allow);
    const MHD_Result ret = MHD_queue_response(connection, status, r);
    MHD_destroy_response(r);
    std::lock_guard<std::mutex> lock(mu);
    ++stats.requests;
    if (status == MHD_HTTP_FORBIDDEN) ++stats.actions_refused;
    if (status == MHD_HTTP_CONTENT_TOO_LARGE) ++stats.bodies_too_large;
    if (status == MHD_HTTP_NOT_FOUND) ++stats.not_found;
    return ret;
  }

  // The page, with a nonce of its own: the only script and style the browser will run.
  MHD_Result QueuePage(MHD_Connection* connection) {
    std::string why;
    const std::string nonce = RandomHex(16, &why);
    if (nonce.empty()) {
      return Queue(connection, MHD_HTTP_INTERNAL_SERVER_ERROR,
                   ToControlReplyLine(HttpError(ControlErrorCode::kInternal,
                                                "cannot draw a nonce for the page: " + why),
                                      "null"));
    }
    std::string page = options.page_html;
    static constexpr std::string_view kPlaceholder = "{{NONCE}}";
    for (size_t at = page.find(kPlaceholder); at != std::string::npos;
         at = page.find(kPlaceholder, at + nonce.size())) {
      page.replace(at, kPlaceholder.size(), nonce);
    }
    MHD_Response* r =
        MHD_create_response_from_buffer(page.size(), page.data(), MHD_RESPMEM_MUST_COPY);
    if (r == nullptr) return MHD_NO;
    const std::string csp = "default-src 'none'; script-src 'nonce-" + nonce +
                            "'; style-src 'nonce-" + nonce +
                            "'; connect-src 'self'; img-src 'self' data:; base-uri 'none'; "
                            "form-action 'none'; frame-ancestors 'none'";
    MHD_add_response_header(r, "Content-Type", "text/html; charset=utf-8");
    MHD_add_response_header(r, "Content-Security-Policy", csp.c_str());
    MHD_add_response_header(r, "Cache-Control", "no-store");
    MHD_add_response_header(r, "X-Content-Type-Options", "nosniff");
    // The address carries the token (calibctl ui): never send it on.
    MHD_add_response_header(r, "Referrer-Policy", "no-referrer");
    const MHD_Result ret = MHD_queue_response(connection, MHD_HTTP_OK, r);
    MHD_destroy_response(r);
    std::lock_guard<std::mutex> lock(mu);
    ++stats.requests;
    return ret;
  }

  MHD_Result QueueReply(MHD_Connection* connection, const json& reply) {
    return Queue(connection, HttpStatusOf(reply), ToControlReplyLine(reply, "null"));
  }

  MHD_Result StartEvents(MHD_Connection* connection, Exchange* x) {
    auto s = std::make_shared<Subscriber>();
    s->connection = connection;
    std::string refused;
    {
      std::lock_guard<std::mutex> lock(mu);
      if (stopping) {
        refused = "the daemon is stopping";
      } else if (subscribers.size() >= options.max_subscribers) {
        refused = "http.max_subscribers = " + std::to_string(options.max_subscribers) +
                  " event streams are open";
      } else {
        subscribers.insert(s);
        ++stats.subscribers_now;
      }
    }
    if (!refused.empty()) {
      return Queue(
          connection, MHD_HTTP_SERVICE_UNAVAILABLE,
          ToControlReplyLine(HttpError(ControlErrorCode::kTooManyClients, refused), "null"));
    }
    s->pending = "retry: 2000\n\n";
    x->subscriber = s;
    MHD_Response* r = MHD_create_response_from_callback(MHD_SIZE_UNKNOWN, 4096, &ReadEvents,
                                                        s.get(), &FreeEvents);
    if (r == nullptr) return MHD_NO;
    MHD_add_response_header(r, "Content-Type", "text/event-stream");
    MHD_add_response_header(r, "Cache-Control", "no-store");
    MHD_add_response_header(r, "X-Content-Type-Options", "nosniff");
    const MHD_Result ret = MHD_queue_response(connection, MHD_HTTP_OK, r);
    MHD_destroy_response(r);
    return ret;
  }

  MHD_Result Access(MHD_Connection* connection, const char* url, const char* method,
                    const char* upload_data, size_t* upload_data_size, void** con_cls) {
    auto* x = static_cast<std::shared_ptr<Exchange>*>(*con_cls);
    if (x == nullptr) {  // the headers: set up, and see the body (if any) next
      auto exchange = std::make_shared<Exchange>();
      exchange->connection = connection;
      *con_cls = new std::shared_ptr<Exchange>(std::move(exchange));
      return MHD_YES;
    }
    Exchange& e = **x;
    if (*upload_data_size != 0) {
      if (e.body.size() + *upload_data_size > options.max_body_bytes) {
        e.body_too_large = true;
        e.body.clear();
      } else if (!e.body_too_large) {
        e.body.append(upload_data, *upload_data_size);
      }
      *upload_data_size = 0;
      return MHD_YES;
    }
    {
      std::lock_guard<std::mutex> lock(e.mu);
      if (e.reply) return QueueReply(connection, *e.reply);
    }
    if (e.dispatched) {  // resumed without a reply: the server stops
      return Queue(connection, MHD_HTTP_SERVICE_UNAVAILABLE,
                   ToControlReplyLine(
                       HttpError(ControlErrorCode::kInternal, "the daemon is stopping"), "null"));
    }
    const std::string path = url != nullptr ? url : "";
    const std::string verb = method != nullptr ? method : "";
    if (path == "/" && !options.page_html.empty()) {
      if (verb != "GET") return Queue(connection, MHD_HTTP_METHOD_NOT_ALLOWED, "{}", "GET");
      return QueuePage(connection);
    }
    if (verb == "GET" && options.resources) {
      HttpResource resource;
      if (options.resources(path, &resource)) {
        return Queue(connection, MHD_HTTP_OK, resource.body, nullptr,
                     resource.content_type.c_str());
      }
    }
    if (path.rfind(kApiPrefix, 0) != 0) {
      return Queue(connection, MHD_HTTP_NOT_FOUND,
                   ToControlReplyLine(HttpError(ControlErrorCode::kUnknownCmd,
                                                "no such path: '" + path.substr(0, 64) + "'"),
                                      "null"));
    }
    const std::string name = path.substr(sizeof(kApiPrefix) - 1);
    if (name == "events") {
      if (verb != "GET") return Queue(connection, MHD_HTTP_METHOD_NOT_ALLOWED, "{}", "GET");
      return StartEvents(connection, &e);
    }
    ControlCommand command;
    if (!ParseControlCommand(name, &command) || command == ControlCommand::kSubscribe) {
      return Queue(connection, MHD_HTTP_NOT_FOUND,
                   ToControlReplyLine(HttpError(ControlErrorCode::kUnknownCmd,
                                                "no such command: '" + name.substr(0, 64) + "'"),
                                      "null"));
    }
    const bool action = IsMutating(command);
    if (verb != (action ? "POST" : "GET")) {
      return Queue(connection, MHD_HTTP_METHOD_NOT_ALLOWED,
                   ToControlReplyLine(HttpError(ControlErrorCode::kBadArgument,
                                                name + " is " + (action ? "POST" : "GET") +
                                                    " only, not " + verb.substr(0, 16)),
                                      "null"),
                   action ? "POST" : "GET");
    }
    if (action) {
      const char* auth = MHD_lookup_connection_value(connection, MHD_HEADER_KIND, "Authorization");
      const std::string given = auth != nullptr ? auth : "";
      const std::string expected = "Bearer " + options.token;
      if (!SameToken(given, expected)) {
        return Queue(connection, MHD_HTTP_FORBIDDEN,
                     ToControlReplyLine(
                         HttpError(ControlErrorCode::kPermissionDenied,
                                   auth == nullptr ? name + " needs the token: Authorization: "
                                                            "Bearer TOKEN (calibctl ui prints it)"
                                                   : name + ": wrong token"),
                         "null"));
      }
    }
    if (e.body_too_large) {
      return Queue(connection, MHD_HTTP_CONTENT_TOO_LARGE,
                   ToControlReplyLine(HttpError(ControlErrorCode::kLineTooLong,
                                                "the body exceeds http.max_body_bytes = " +
                                                    std::to_string(options.max_body_bytes)),
                                      "null"));
    }
    // The body's arguments, read by the control socket's own parser.
    json line = json::object();
    if (!e.body.empty()) {
      json args = json::parse(e.body, nullptr, /*allow_exceptions=*/false);
      if (!args.is_object()) {
        return Queue(connection, MHD_HTTP_BAD_REQUEST,
                     ToControlReplyLine(HttpError(ControlErrorCode::kNotAnObject,
                                                  "the body must be a JSON object of the "
                                                  "command's arguments"),
                                        "null"));
      }
      if (args.contains("cmd") || args.contains("id")) {
        return Queue(connection, MHD_HTTP_BAD_REQUEST,
                     ToControlReplyLine(HttpError(ControlErrorCode::kBadArgument,
                                                  "the body holds the arguments only: the "
                                                  "command is the path, and there is no id"),
                                        "null"));
      }
      line = std::move(args);
    }
    line["cmd"] = name;
    const ParsedControlRequest parsed = ParseControlRequest(line.dump());
    if (!parsed.ok) return QueueReply(connection, ErrorReply(nullptr, parsed.error));

    e.dispatched = true;
    std::weak_ptr<Exchange> weak = *x;
    handler(parsed.request, [weak](json reply) {
      const std::shared_ptr<Exchange> exchange = weak.lock();
      if (!exchange) return;
      bool resume = false;
      {
        std::lock_guard<std::mutex> lock(exchange->mu);
        if (exchange->reply) return;  // the first call counts
        exchange->reply = std::move(reply);
        if (exchange->suspended) {
          exchange->suspended = false;
          resume = true;
        }
      }
      if (resume) MHD_resume_connection(exchange->connection);
    });
    std::lock_guard<std::mutex> lock(e.mu);
    if (e.reply) return QueueReply(connection, *e.reply);
    // The reply comes later: park the connection (and keep the exchange alive for it).
    bool stopped = false;
    {
      std::lock_guard<std::mutex> g(mu);
      stopped = stopping;
      if (!stopped) waiting.insert(*x);
    }
    if (stopped) {
      return Queue(connection, MHD_HTTP_SERVICE_UNAVAILABLE,
                   ToControlReplyLine(
                       HttpError(ControlErrorCode::kInternal, "the daemon is stopping"), "null"));
    }
    e.suspended = true;
    MHD_suspend_connection(connection);
    return MHD_YES;
  }

  static MHD_Result AccessCallback(void* cls, MHD_Connection* connection, const char* url,
                                   const char* method, const char*, const char* upload_data,
                                   size_t* upload_data_size, void** con_cls) {
    return static_cast<Impl*>(cls)->Access(connection, url, method, upload_data, upload_data_size,
                                           con_cls);
  }
  static void CompletedCallback(void* cls, MHD_Connection*, void** con_cls,
                                MHD_RequestTerminationCode) {
    static_cast<Impl*>(cls)->Completed(con_cls);
  }

  void Completed(void** con_cls) {
    auto* x = static_cast<std::shared_ptr<Exchange>*>(*con_cls);
    if (x == nullptr) return;
    {
      std::lock_guard<std::mutex> lock(mu);
      waiting.erase(*x);
      if ((*x)->subscriber) {
        if (subscribers.erase((*x)->subscriber) > 0) --stats.subscribers_now;
      }
    }
    completed_cv.notify_all();
    delete x;
    *con_cls = nullptr;
  }
};

namespace {

void LogCallback(void*, const char* format, va_list ap) {
  char buf[512];
  std::vsnprintf(buf, sizeof(buf), format, ap);
  std::string line(buf);
  while (!line.empty() && (line.back() == '\n' || line.back() == '\r')) line.pop_back();
  spdlog::debug("http: {}", line);
}

}  // namespace

std::unique_ptr<HttpServer> HttpServer::Start(const HttpServerOptions& options, Handler handler,
                                              std::string* error) {
  if (const auto problems = options.Validate(); !problems.empty()) {
    *error = problems.front();
    return nullptr;
  }
  HttpListenAddress address;
  ParseHttpListenAddress(options.listen, &address, error);
  auto impl = std::make_unique<Impl>();
  impl->options = options;
  impl->handler = std::move(handler);

  sockaddr_storage storage{};
  if (address.ipv6) {
    auto* a = reinterpret_cast<sockaddr_in6*>(&storage);
    a->sin6_family = AF_INET6;
    a->sin6_port = htons(address.port);
    ::inet_pton(AF_INET6, address.host.c_str(), &a->sin6_addr);
  } else {
    auto* a = reinterpret_cast<sockaddr_in*>(&storage);
    a->sin_family = AF_INET;
    a->sin_port = htons(address.port);
    ::inet_pton(AF_INET, address.host.c_str(), &a->sin_addr);
  }
  unsigned flags = MHD_USE_EPOLL_INTERNAL_THREAD | MHD_ALLOW_SUSPEND_RESUME | MHD_USE_ERROR_LOG;
  if (address.ipv6) flags |= MHD_USE_IPv6;
  errno = 0;
  impl->daemon = MHD_start_daemon(
      flags, address.port, nullptr, nullptr, &Impl::AccessCallback, impl.get(),  //
      MHD_OPTION_SOCK_ADDR, reinterpret_cast<sockaddr*>(&storage),               //
      MHD_OPTION_CONNECTION_LIMIT, static_cast<unsigned>(options.max_connections),
      MHD_OPTION_PER_IP_CONNECTION_LIMIT,
      static_cast<unsigned>(options.max_connections_per_address), MHD_OPTION_CONNECTION_TIMEOUT,
      static_cast<unsigned>(options.connection_timeout_s), MHD_OPTION_CONNECTION_MEMORY_LIMIT,
      options.connection_memory_bytes, MHD_OPTION_NOTIFY_COMPLETED, &Impl::CompletedCallback,
      impl.get(),                                         //
      MHD_OPTION_EXTERNAL_LOGGER, &LogCallback, nullptr,  //
      MHD_OPTION_END);
  if (impl->daemon == nullptr) {
    *error = "http.listen = '" + options.listen + "': cannot listen there" +
             (errno != 0 ? std::string(": ") + std::strerror(errno) : std::string());
    return nullptr;
  }
  const MHD_DaemonInfo* info = MHD_get_daemon_info(impl->daemon, MHD_DAEMON_INFO_BIND_PORT);
  impl->port = info != nullptr ? info->port : address.port;
  impl->url = "http://" + (address.ipv6 ? "[" + address.host + "]" : address.host) + ":" +
              std::to_string(impl->port) + "/";
  Impl* raw = impl.get();
  impl->keepalive = std::thread([raw] {
    std::unique_lock<std::mutex> lock(raw->mu);
    const auto interval =
        std::chrono::milliseconds(static_cast<int64_t>(raw->options.keepalive_s * 1000.0));
    while (!raw->stopping) {
      raw->keepalive_cv.wait_for(lock, interval);
      if (raw->stopping) break;
      lock.unlock();
      raw->Broadcast(": keep-alive\n\n");
      lock.lock();
    }
  });
  return std::unique_ptr<HttpServer>(new HttpServer(std::move(impl)));
}

HttpServer::HttpServer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
HttpServer::~HttpServer() { Stop(); }

void HttpServer::Stop() {
  if (impl_->daemon == nullptr) return;
  std::vector<std::shared_ptr<Subscriber>> subscribers;
  std::vector<std::shared_ptr<Exchange>> waiting;
  {
    std::lock_guard<std::mutex> lock(impl_->mu);
    impl_->stopping = true;
    subscribers.assign(impl_->subscribers.begin(), impl_->subscribers.end());
    waiting.assign(impl_->waiting.begin(), impl_->waiting.end());
  }
  impl_->keepalive_cv.notify_all();
  if (impl_->keepalive.joinable()) impl_->keepalive.join();
  // libmicrohttpd must not stop with a suspended connection: resume each one (an event
  // stream then ends, a request waiting for its reply gets 503).
  for (const auto& s : subscribers) {
    bool resume = false;
    {
      std::lock_guard<std::mutex> lock(s->mu);
      s->ending = true;
      if (s->suspended) {
        s->suspended = false;
        resume = true;
      }
    }
    if (resume) MHD_resume_connection(s->connection);
  }
  for (const auto& x : waiting) {
    bool resume = false;
    {
      std::lock_guard<std::mutex> lock(x->mu);
      if (x->suspended) {
        x->suspended = false;
        resume = true;
      }
    }
    if (resume) MHD_resume_connection(x->connection);
  }
  // Let the polling thread send those answers (bounded: a client that does not read them is
  // closed by the stop).
  {
    std::unique_lock<std::mutex> lock(impl_->mu);
    impl_->completed_cv.wait_for(lock, std::chrono::seconds(2), [&] {
      return impl_->waiting.empty() && impl_->subscribers.empty();
    });
  }
  MHD_stop_daemon(impl_->daemon);
  impl_->daemon = nullptr;
}

void HttpServer::Publish(const std::string& kind, const nlohmann::json& data) {
  {
    std::lock_guard<std::mutex> lock(impl_->mu);
    if (impl_->stopping) return;
    ++impl_->stats.events_published;
    if (impl_->subscribers.empty()) return;  // no page open: nothing to format
  }
  const std::string message = EventMessage(kind, data).dump();
  impl_->Broadcast("event: " + kind + "\ndata: " + message + "\n\n");
}

uint16_t HttpServer::port() const { return impl_->port; }
std::string HttpServer::url() const { return impl_->url; }

HttpServer::Stats HttpServer::stats() const {
  std::lock_guard<std::mutex> lock(impl_->mu);
  return impl_->stats;
}

}  // namespace calibd
