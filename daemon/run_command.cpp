// `calibd run --config FILE [--once] [--timeout S]`: the daemon for one camera.
//
// Start-up order (systemd's Type=notify sees READY only when clients can connect):
//   1. load and check the configuration, then the paths it names (CheckConfiguredPaths):
//      any problem -> every problem printed, exit 78 (EX_CONFIG, not restarted by the unit);
//   2. take the control socket from systemd (socket activation; a socket for another path is
//      a configuration error, 78);
//   3. open the state directory and restore the session (CalibrationService::Create);
//   4. start the control server on the inherited socket, or create the socket;
//   5. start acquisition (a camera that is absent or dies is a state shown in `status`, not a
//      start failure), then notify READY.
// A failure in steps 3-4 that the path checks did not foresee (another daemon holds the state
// directory or answers on the socket, a full disk, an I/O error) is a runtime failure: exit 1,
// which the unit restarts after RestartSec=.
//
// The main thread then only waits for signals and pings the systemd watchdog:
//   - SIGTERM, SIGINT: STOPPING, the calibration is cancelled, acquisition stopped, the
//     session saved, the socket closed (and its file removed unless systemd owns it); exit 0.
//   - SIGHUP (`systemctl reload`): the configuration file is read again (ReloadConfig below).
//     Applied at once: log.level and verify.every_s. Every other key that changed is named in
//     the log as needing a restart, and its running value stays in force. A file that is not
//     valid changes nothing: the errors are logged, each naming its key. The daemon logs to
//     stderr only (the journal under systemd), so there is no log file to reopen.
//
// --once (the README's demonstration, and what scripts use on a recording): start capturing,
// calibrate as soon as the capture is complete (the scheduler is ready, or a recording has
// nothing more to show), save the result if it passes the quality gate, print it and exit: 0
// when a calibration was activated, kExitVerdictFail (12) when the calibration finished but
// failed the quality gate (kept as the candidate, not activated), 1 otherwise. The control
// socket serves meanwhile, so `calibctl watch` can follow it.
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "core/calibration_document.h"
#include "daemon/calibration_service.h"
#include "daemon/config.h"
#include "daemon/control_server.h"
#include "daemon/http_server.h"
#include "daemon/metrics.h"
#include "daemon/mqtt_publisher.h"
#include "daemon/mqtt_telemetry.h"
#include "daemon/operator_page.h"
#include "daemon/run_command.h"
#include "daemon/systemd_integration.h"
#include "drivers/aravis_source.h"
#include "drivers/replay_source.h"
#include "protocol/replies.h"
#include "protocol/status.h"
#include "runtime/atomic_file.h"
#include "runtime/exit_codes.h"

namespace calibd {
namespace {

using nlohmann::json;

constexpr const char* kUsage =
    "usage: calibd run --config FILE [--once] [--timeout S]\n"
    "  --config FILE   the camera's configuration (config/README.md)\n"
    "  --once          capture, calibrate when the capture is complete, save if the result\n"
    "                  passes the quality gate, print it and exit\n"
    "  --timeout S     with --once: give up after S seconds (default 600, at most 1000000)\n"
    "signals: SIGTERM/SIGINT stop (exit 0); SIGHUP re-reads the configuration: log.level and\n"
    "verify.every_s apply at once, other changes are logged as needing a restart\n"
    "exit status: 0 (--once: a calibration was activated), 1 runtime failure, 2 usage error,\n"
    "12 --once: the calibration failed its quality gate (kept as the candidate),\n"
    "78 configuration error (nothing was started)\n";

struct RunArgs {
  std::string config;
  bool once = false;
  double timeout_s = 600.0;
};

// Parses the arguments; returns an error message or "".
std::string ParseArgs(const std::vector<std::string>& args, RunArgs* out) {
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    auto value = [&](std::string* v) {
      if (i + 1 >= args.size()) return false;
      *v = args[++i];
      return true;
    };
    if (a == "--config") {
      if (!value(&out->config)) return "--config needs a file";
    } else if (a == "--once") {
      out->once = true;
    } else if (a == "--timeout") {
      std::string v;
      if (!value(&v)) return "--timeout needs a number of seconds";
      char* end = nullptr;
      out->timeout_s = std::strtod(v.c_str(), &end);
      // Bounded so that the deadline (int64 milliseconds) cannot overflow.
      if (end == v.c_str() || *end != '\0' || !(out->timeout_s > 0) || !(out->timeout_s <= 1e6)) {
        return "--timeout " + v + ": expected a number of seconds in (0, 1000000]";
      }
    } else {
      return "unknown argument '" + a + "'";
    }
  }
  if (out->config.empty()) return "--config FILE is required";
  return "";
}

// Waits up to `ms` for SIGTERM/SIGINT (blocked in every thread, see RunRunCommand) while
// pinging the watchdog; true when one arrived. A SIGHUP meanwhile calls `reload` and the wait
// goes on.
bool WaitForSignal(const sigset_t& signals, std::chrono::milliseconds ms,
                   const std::function<void()>& reload) {
  const auto watchdog = WatchdogInterval();
  const auto deadline = std::chrono::steady_clock::now() + ms;
  while (true) {
    auto left = deadline - std::chrono::steady_clock::now();
    if (left <= std::chrono::nanoseconds(0)) return false;
    // Ping at least every half watchdog interval (and every second regardless).
    auto slice = std::min<std::chrono::nanoseconds>(left, std::chrono::seconds(1));
    if (watchdog) slice = std::min<std::chrono::nanoseconds>(slice, *watchdog / 2);
    timespec ts{static_cast<time_t>(slice.count() / 1000000000),
                static_cast<long>(slice.count() % 1000000000)};
    const int sig = sigtimedwait(&signals, nullptr, &ts);
    NotifyWatchdog();
    if (sig == SIGTERM || sig == SIGINT) {
      spdlog::info("received {}: stopping", sig == SIGTERM ? "SIGTERM" : "SIGINT");
      return true;
    }
    if (sig == SIGHUP) reload();
  }
}

// What kind of file `st` describes, for messages ("a regular file").
std::string FileKind(const struct stat& st) {
  if (S_ISREG(st.st_mode)) return "a regular file";
  if (S_ISDIR(st.st_mode)) return "a directory";
  if (S_ISLNK(st.st_mode)) return "a symbolic link";
  if (S_ISFIFO(st.st_mode)) return "a FIFO";
  if (S_ISSOCK(st.st_mode)) return "a socket";
  if (S_ISCHR(st.st_mode)) return "a character device";
  if (S_ISBLK(st.st_mode)) return "a block device";
  return "a special file";
}

// The deepest existing ancestor of `path` (itself when it exists), its stat in *st; "" with
// *error_number when an ancestor cannot be examined for another reason than not existing.
std::string ExistingAncestor(const std::string& path, struct stat* st, int* error_number) {
  namespace fs = std::filesystem;
  fs::path p = fs::path(path).lexically_normal();
  while (true) {
    if (::stat(p.c_str(), st) == 0) return p.string();
    if (errno != ENOENT && errno != ENOTDIR) {
      *error_number = errno;
      return "";
    }
    if (!p.has_parent_path() || p.parent_path() == p) {
      *error_number = ENOENT;
      return "";
    }
    p = p.parent_path();
  }
}

// Start-up checks of the paths the configuration names, before anything is opened: problems
// that only an edit of the configuration (or of the file system it names) can fix, so they
// are configuration errors (exit 78) rather than failures a restart may cure. Root passes
// every access() check, as it passes the real operations.
// A password file or a PEM file (a certificate chain) is a few KiB.
constexpr off_t kMaxMqttFileBytes = 1 << 20;

std::vector<std::string> CheckConfiguredPaths(const Config& config, bool socket_inherited) {
  std::vector<std::string> errors;
  // state_dir: a writable directory, or one that can be created (StateStore::Open creates it
  // with its missing parents).
  {
    const std::string& dir = config.state_dir;
    const std::string key = "state_dir = \"" + dir + "\": ";
    struct stat st {};
    int error_number = 0;
    const std::string found = ExistingAncestor(dir, &st, &error_number);
    const bool exists =
        !found.empty() && found == std::filesystem::path(dir).lexically_normal().string();
    if (found.empty()) {
      errors.push_back(key + "cannot be examined: " + std::strerror(error_number));
    } else if (exists && !S_ISDIR(st.st_mode)) {
      errors.push_back(key + "is " + FileKind(st) + ", not a directory");
    } else if (exists && ::access(found.c_str(), W_OK | X_OK) != 0) {
      errors.push_back(key + "the directory is not writable: " + std::strerror(errno));
    } else if (!exists && !S_ISDIR(st.st_mode)) {
      errors.push_back(key + "cannot be created: '" + found + "' is " + FileKind(st) +
                       ", not a directory");
    } else if (!exists && ::access(found.c_str(), W_OK | X_OK) != 0) {
      errors.push_back(key + "cannot be created in '" + found + "': " + std::strerror(errno));
    }
  }
  // control.socket: bound by the control server unless systemd passed it. Its folder must
  // exist (the daemon does not create it; under systemd the socket unit does) and be
  // writable; a file already at the path must be a socket (a stale one is replaced).
  if (!socket_inherited) {
    const std::string& path = config.control.socket;
    const std::string key = "control.socket = \"" + path + "\": ";
    const std::filesystem::path folder = std::filesystem::path(path).parent_path();
    struct stat st {};
    if (::stat(folder.c_str(), &st) != 0) {
      errors.push_back(key + "its directory '" + folder.string() + "' cannot be used: " +
                       std::strerror(errno) + " (the daemon does not create it)");
    } else if (!S_ISDIR(st.st_mode)) {
      errors.push_back(key + "'" + folder.string() + "' is " + FileKind(st) + ", not a directory");
    } else if (::access(folder.c_str(), W_OK | X_OK) != 0) {
      errors.push_back(key + "its directory '" + folder.string() +
                       "' is not writable: " + std::strerror(errno));
    } else if (::lstat(path.c_str(), &st) == 0 && !S_ISSOCK(st.st_mode)) {
      errors.push_back(key + "is " + FileKind(st) +
                       ", not a socket; it is left alone (remove it or choose another path)");
    }
  }
  // mqtt's files: read at start (the password) or by the TLS library at each connection, so a
  // missing one would otherwise show only as a broker that never connects.
  if (!config.mqtt.host.empty()) {
    const MqttConfig& m = config.mqtt;
    const std::pair<const char*, const std::string*> files[] = {
        {"mqtt.password_file", &m.password_file},
        {"mqtt.tls.ca_file", &m.tls.ca_file},
        {"mqtt.tls.cert_file", &m.tls.cert_file},
        {"mqtt.tls.key_file", &m.tls.key_file}};
    for (const auto& [name, path] : files) {
      if (path->empty()) continue;
      const std::string key = std::string(name) + " = \"" + *path + "\": ";
      struct stat st {};
      if (::stat(path->c_str(), &st) != 0) {
        errors.push_back(key + "cannot be used: " + std::strerror(errno));
      } else if (!S_ISREG(st.st_mode)) {
        errors.push_back(key + "is " + FileKind(st) + ", not a regular file");
      } else if (::access(path->c_str(), R_OK) != 0) {
        errors.push_back(key + "cannot be read: " + std::strerror(errno));
      } else if (st.st_size > kMaxMqttFileBytes) {
        errors.push_back(key + std::to_string(st.st_size) + " bytes, at most " +
                         std::to_string(kMaxMqttFileBytes) + " allowed");
      }
    }
  }
  return errors;
}

// The MQTT client in front of the service, and the telemetry that feeds it. The password is
// the first line of mqtt.password_file (checked by CheckConfiguredPaths). nullptr with
// *error when the file cannot be read after all.
std::unique_ptr<MqttPublisher> StartMqtt(const Config& config, CalibrationService* svc,
                                         std::string* error) {
  const MqttConfig& m = config.mqtt;
  MqttOptions o;
  o.host = m.host;
  o.port = m.port;
  o.client_id = m.client_id;
  o.topic_prefix = m.topic_prefix;
  o.instance = config.instance;
  o.username = m.username;
  if (!m.password_file.empty()) {
    std::ifstream in(m.password_file, std::ios::binary);
    // Its first line; an empty file is an empty password.
    if (!in || (!std::getline(in, o.password) && !in.eof())) {
      *error = "mqtt.password_file = \"" + m.password_file + "\": cannot be read";
      return nullptr;
    }
    if (!o.password.empty() && o.password.back() == '\r') o.password.pop_back();
  }
  o.tls_ca_file = m.tls.ca_file;
  o.tls_cert_file = m.tls.cert_file;
  o.tls_key_file = m.tls.key_file;
  o.keepalive_s = m.keepalive_s;
  o.qos = m.qos;
  o.commands = m.commands;
  return MqttPublisher::Start(
      o,
      // As the control socket's: read-only requests answered at once, the others later.
      [svc](const ControlRequest& request, MqttPublisher::Reply reply) {
        svc->HandleRequest(request, [reply](nlohmann::json r) { reply(std::move(r)); });
      },
      error);
}

// The keys SIGHUP applies without a restart (config/README.md, "Reloading").
const std::set<std::string> kReloadableKeys = {"log.level", "verify.every_s"};

// Every key whose value differs between two ConfigToJson() documents, as "a.b" paths: objects
// are compared key by key, anything else (numbers, strings, lists) as a whole.
void ChangedKeys(const json& before, const json& after, const std::string& path,
                 std::vector<std::string>* out) {
  if (before.is_object() && after.is_object()) {
    std::set<std::string> keys;
    for (const auto& [k, v] : before.items()) keys.insert(k);
    for (const auto& [k, v] : after.items()) keys.insert(k);
    for (const auto& k : keys) {
      const std::string child = path.empty() ? k : path + "." + k;
      ChangedKeys(before.value(k, json()), after.value(k, json()), child, out);
    }
  } else if (before != after) {
    out->push_back(path);
  }
}

// An error text as it may be printed: a key name from the file may hold any character, so
// control characters are written as \xNN and the text is cut at 512 bytes.
std::string Printable(const std::string& text) {
  constexpr size_t kMaxBytes = 512;
  std::string out;
  for (const char c : text) {
    if (out.size() >= kMaxBytes) return out + "...";
    const auto byte = static_cast<unsigned char>(c);
    if (byte < 0x20 || byte == 0x7f) {
      char escaped[8];
      std::snprintf(escaped, sizeof escaped, "\\x%02x", byte);
      out += escaped;
    } else {
      out += c;
    }
  }
  return out;
}

std::string Join(const std::vector<std::string>& items, const std::string& separator) {
  std::string out;
  for (const auto& item : items) out += (out.empty() ? "" : separator) + item;
  return out;
}

// SIGHUP: re-reads the configuration file and applies what can change without a restart.
// Runs on the main thread; `running` is the configuration in force (updated here).
void ReloadConfig(const std::string& path, Config* running, CalibrationService* service) {
  NotifyReloading();
  spdlog::info("received SIGHUP: re-reading the configuration {}", path);
  const ConfigLoadResult loaded = LoadConfig(path);
  if (!loaded.ok()) {
    std::vector<std::string> errors;
    for (const auto& e : loaded.errors) errors.push_back(Printable(e));
    spdlog::error(
        "SIGHUP: {} has {} problem(s), nothing was changed (the running "
        "configuration stays in force): {}",
        path, errors.size(), Join(errors, "; "));
    NotifyReady("");
    return;
  }
  const json before = ConfigToJson(*running);
  const json after = ConfigToJson(loaded.config);
  std::vector<std::string> changed;
  ChangedKeys(before, after, "", &changed);
  std::vector<std::string> applied, need_restart;
  for (const std::string& key : changed) {
    if (kReloadableKeys.count(key) == 0) {
      need_restart.push_back(key);
      continue;
    }
    const json::json_pointer pointer("/" + std::string(key).replace(key.find('.'), 1, "/"));
    applied.push_back(key + " " + before.at(pointer).dump() + " -> " + after.at(pointer).dump());
  }
  if (running->log.level != loaded.config.log.level) {
    running->log.level = loaded.config.log.level;
    spdlog::set_level(spdlog::level::from_str(running->log.level));
  }
  if (running->verify.every_s != loaded.config.verify.every_s) {
    running->verify.every_s = loaded.config.verify.every_s;
    service->SetVerifyEverySeconds(running->verify.every_s);
  }
  if (changed.empty()) {
    spdlog::info("SIGHUP: {} reloaded, nothing changed", path);
  } else {
    spdlog::info(
        "SIGHUP: {} reloaded; applied: {}; need a restart to apply (the running "
        "values stay in force): {}",
        path, applied.empty() ? "nothing" : Join(applied, ", "),
        need_restart.empty() ? "nothing" : Join(need_restart, ", "));
  }
  NotifyReady("");
}

std::unique_ptr<FrameSource> MakeSource(const CameraConfig& camera) {
  if (camera.source == CameraConfig::Source::kAravis) {
    return std::make_unique<AravisSource>(camera.aravis);
  }
  return std::make_unique<ReplaySource>(camera.replay);
}

void PrintResult(const CalibrationDocument& doc) {
  const CameraIntrinsics& k = doc.intrinsics;
  std::printf("calibration: %s, %s, RMS %.4f px over %zu views\n", doc.method.c_str(),
              doc.termination.c_str(), doc.rms_px, doc.views.size());
  std::fputs(k.Text().c_str(), stdout);
  if (doc.HasValidation()) {
    std::printf("held-out (leave one view out) RMS %.4f px\n", doc.validation.held_out_rms_px);
  }
  if (!doc.verdict.empty()) {
    std::printf("verdict: %s\n", doc.verdict.c_str());
    for (const VerdictReason& r : doc.verdict_reasons) std::printf("  - %s\n", r.Message().c_str());
  }
}

// The message of an error reply ("" when it has none).
std::string ErrorMessageOf(const json& reply) {
  const auto view = reply.get<protocol::ErrorReplyView>();
  if (view.error && view.error->message) return *view.error->message;
  return view.error_text.value_or("");
}

// The HTTP server in front of the service: a new token in STATE_DIR/http_token (0640: the
// daemon's user and group), then the server; the service shows its page and token file in
// status (for `calibctl ui`).
std::unique_ptr<HttpServer> StartHttp(const Config& config, CalibrationService* svc,
                                      std::string* error) {
  const std::string token = RandomHex(32, error);
  if (token.empty()) {
    *error = "cannot draw the token: " + *error;
    return nullptr;
  }
  const std::string token_file = config.state_dir + "/http_token";
  if (!WriteFileAtomically(token_file, token + "\n", 0640, error)) return nullptr;
  HttpServerOptions o;
  o.listen = config.http.listen;
  o.token = token;
  o.max_connections = static_cast<size_t>(config.http.max_connections);
  o.max_connections_per_address = static_cast<size_t>(config.http.max_connections_per_address);
  o.max_subscribers = static_cast<size_t>(config.http.max_subscribers);
  o.connection_timeout_s = config.http.connection_timeout_s;
  o.page_html = OperatorPageHtml();
  o.resources = [svc](const std::string& path, HttpResource* resource) {
    if (path == "/metrics") {  // read-only, open as GET /api/status
      resource->content_type = kPrometheusContentType;
      MetricsContext context;  // now
      context.version = CALIBD_VERSION;
      resource->body = PrometheusExposition(svc->TypedStatus(), context);
      return true;
    }
    if (path != "/api/live") return false;
    resource->body = svc->LiveViewJson();
    return true;
  };
  auto http = HttpServer::Start(
      o,
      // As the control socket's: read-only requests answered at once, the others later.
      [svc](const ControlRequest& request, HttpServer::Respond respond) {
        svc->HandleRequest(request, [respond](nlohmann::json reply) { respond(std::move(reply)); });
      },
      error);
  if (!http) return nullptr;
  const std::string url = http->url();
  svc->SetHttpStatus(protocol::HttpStatus{url, token_file});
  spdlog::info("http {} (the actions' token in {})", url, token_file);
  return http;
}

}  // namespace

int RunRunCommand(const std::vector<std::string>& args) {
  RunArgs run;
  for (const auto& a : args) {
    if (a == "--help" || a == "-h") {
      std::fputs(kUsage, stdout);
      return 0;
    }
  }
  if (const std::string e = ParseArgs(args, &run); !e.empty()) {
    std::fprintf(stderr, "calibd run: %s\n%s", e.c_str(), kUsage);
    return 2;
  }

  // SIGTERM, SIGINT and SIGHUP are taken by the main thread only (sigtimedwait): block them
  // before anything else (a SIGHUP during start-up must not kill the daemon: it is served by
  // the first wait) and before any thread starts, so every thread inherits the mask. A
  // client that disconnects must not kill the daemon: SIGPIPE is ignored (the server also
  // writes with MSG_NOSIGNAL).
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  sigaddset(&signals, SIGHUP);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);
  signal(SIGPIPE, SIG_IGN);

  const ConfigLoadResult loaded = LoadConfig(run.config);
  if (!loaded.ok()) {
    for (const auto& e : loaded.errors) {
      std::fprintf(stderr, "calibd run: %s\n", Printable(e).c_str());
    }
    std::fprintf(stderr, "calibd run: %zu problem(s) in %s; nothing was started\n",
                 loaded.errors.size(), run.config.c_str());
    return ConfigExitStatus(loaded.errors);
  }
  // The configuration in force; SIGHUP updates the parts it applies.
  Config config = loaded.config;

  // systemd's socket first: whether the control socket path is ours to check depends on it.
  std::string error;
  const int listen_fd = TakeListenSocket(config.control.socket, &error);
  if (listen_fd < 0 && !error.empty()) {
    // systemd handed over a socket for another path: only an edit of the configuration (or
    // of the socket unit) fixes that, so do not let the unit restart in a loop.
    std::fprintf(stderr, "calibd run: %s\n", error.c_str());
    std::fprintf(stderr, "calibd run: 1 problem(s) in %s; nothing was started\n",
                 run.config.c_str());
    return kExitConfigError;
  }
  if (const auto problems = CheckConfiguredPaths(config, listen_fd >= 0); !problems.empty()) {
    for (const auto& e : problems) {
      std::fprintf(stderr, "calibd run: %s\n", Printable(e).c_str());
    }
    std::fprintf(stderr, "calibd run: %zu problem(s) in %s; nothing was started\n", problems.size(),
                 run.config.c_str());
    return kExitConfigError;
  }

  auto logger = spdlog::stderr_color_mt("calibd");
  spdlog::set_default_logger(logger);
  spdlog::set_level(spdlog::level::from_str(config.log.level));
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ %v");
  spdlog::info("calibd {} starting: config {}, camera {}, state {}", CALIBD_VERSION, run.config,
               CameraSourceName(config.camera.source), config.state_dir);

  std::atomic<ControlServer*> server_ptr{nullptr};
  std::atomic<HttpServer*> http_ptr{nullptr};
  std::atomic<MqttTelemetry*> telemetry_ptr{nullptr};
  auto service = CalibrationService::Create(
      config, MakeSource(config.camera),
      [&server_ptr, &http_ptr, &telemetry_ptr](const std::string& kind, const json& data) {
        if (ControlServer* s = server_ptr.load()) s->Publish(kind, data);
        if (HttpServer* h = http_ptr.load()) h->Publish(kind, data);
        if (MqttTelemetry* t = telemetry_ptr.load()) t->OnEvent(kind, data);
      },
      &error);
  if (!service) {
    // The paths were checked above: what is left (the directory is locked by another daemon,
    // a full disk, an I/O error) may pass by itself, so a restart is worth it.
    spdlog::critical("{}", error);
    return 1;
  }

  ControlServerOptions server_options;
  server_options.socket_path = config.control.socket;
  server_options.listen_fd = listen_fd;
  server_options.policy.allow_uids = config.control.allow_uids;
  server_options.policy.allow_gids = config.control.allow_gids;
  server_options.policy.daemon_uid = static_cast<uint32_t>(getuid());
  server_options.max_clients = static_cast<size_t>(config.control.max_clients);
  server_options.max_clients_per_uid = static_cast<size_t>(config.control.max_clients_per_uid);
  server_options.reserved_privileged = static_cast<size_t>(config.control.reserved_privileged);
  server_options.idle_timeout_s = config.control.idle_timeout_s;
  server_options.daemon_version = CALIBD_VERSION;
  CalibrationService* svc = service.get();
  // MQTT before anything can change the state, so the broker sees every change; it never
  // waits for the broker (one that is down is retried in the background).
  std::unique_ptr<MqttPublisher> mqtt;
  std::unique_ptr<MqttTelemetry> telemetry;
  // On every way out (an early return too), before the two above go: the service outlives
  // them and must not reach them.
  struct Detach {
    std::atomic<MqttTelemetry*>* telemetry;
    CalibrationService* svc;
    ~Detach() {
      telemetry->store(nullptr);
      svc->SetMqttStatusSource(nullptr);
    }
  } detach{&telemetry_ptr, svc};
  if (!config.mqtt.host.empty()) {
    mqtt = StartMqtt(config, svc, &error);
    if (!mqtt) {
      spdlog::critical("{}", error);
      return 1;
    }
    telemetry =
        std::make_unique<MqttTelemetry>(mqtt.get(), config.mqtt.status_every_s, config.instance);
    telemetry->Prime(svc->TypedStatus(), svc->Active().get());
    telemetry_ptr.store(telemetry.get());
    MqttPublisher* client = mqtt.get();
    const std::string broker = config.mqtt.host + ":" + std::to_string(config.mqtt.port);
    svc->SetMqttStatusSource([client, broker] {
      const MqttPublisher::Stats s = client->stats();
      protocol::MqttStatus m;
      m.broker = broker;
      m.topic_prefix = client->topic_prefix();
      m.connected = s.connected;
      m.connects = s.connects;
      m.published = s.published;
      m.status_dropped = s.periodic_dropped;
      m.events_dropped = s.events_dropped;
      m.queued = s.queued;
      m.commands = s.commands;
      if (!s.last_error.empty()) m.last_error = s.last_error;
      return m;
    });
    spdlog::info("mqtt {} as {}, topics {}/... (commands {})", broker, config.mqtt.client_id,
                 config.mqtt.topic_prefix, config.mqtt.commands ? "on" : "off");
  }
  // HTTP first: a client of the control socket sees the page's address in its first status.
  std::unique_ptr<HttpServer> http;
  if (!config.http.listen.empty()) {
    http = StartHttp(config, svc, &error);
    if (!http) {
      // A port taken by another program, a full disk for the token: may pass, so a restart
      // is worth it (the address itself was checked with the configuration).
      spdlog::critical("http: {}", error);
      return 1;
    }
    http_ptr.store(http.get());
  }
  auto server = ControlServer::StartAsync(
      server_options,
      // Read-only requests are answered on the server thread; the others on the service's
      // request thread, which gives the reply to the server when done (cancel, save).
      [svc](const ControlRequest& request, const PeerCredentials&,
            ControlServer::Responder respond) {
        svc->HandleRequest(request, [respond](nlohmann::json reply) { respond(std::move(reply)); });
      },
      &error);
  if (!server) {
    // As above: the path was checked, so this is another daemon answering on the socket or a
    // system call failing, a runtime failure.
    spdlog::critical("control socket: {}", error);
    return 1;
  }
  server_ptr.store(server.get());
  spdlog::info("control socket {}{}", server->socket_path(),
               server_options.listen_fd >= 0 ? " (from systemd)" : "");
  const auto reload = [&] { ReloadConfig(run.config, &config, svc); };

  service->Start();
  NotifyReady("listening on " + server->socket_path());

  int status = 0;
  bool stopped = false;
  if (run.once) {
    const auto deadline = std::chrono::steady_clock::now() +
                          std::chrono::milliseconds(static_cast<int64_t>(run.timeout_s * 1000.0));
    auto time_left = [&] {
      return std::chrono::duration_cast<std::chrono::milliseconds>(
          deadline - std::chrono::steady_clock::now());
    };
    auto request = [&](ControlCommand command, bool force = false) {
      ControlRequest r;
      r.command = command;
      r.force = force;
      return service->HandleRequest(r);
    };
    status = 1;
    json reply = request(ControlCommand::kStartCapture);
    if (!protocol::IsOkReply(reply)) spdlog::warn("start_capture: {}", reply.dump());
    // Capture until complete, checking for signals between short waits.
    while (!stopped && !service->CaptureComplete() && time_left().count() > 0) {
      service->WaitForCaptureComplete(std::chrono::milliseconds(200));
      stopped = WaitForSignal(signals, std::chrono::milliseconds(1), reload);
    }
    if (!stopped && !service->CaptureComplete()) {
      spdlog::error(
          "--once: capture not complete after {} s: {}", run.timeout_s,
          json(service->TypedStatus().capture.value_or(protocol::CaptureStatus{})).dump());
    } else if (!stopped) {
      reply = request(ControlCommand::kCalibrate);
      if (!protocol::IsOkReply(reply)) {
        spdlog::error("calibrate: {}", ErrorMessageOf(reply));
      } else {
        while (
            !stopped && time_left().count() > 0 &&
            service->WaitForState({ServiceState::kDone, ServiceState::kFailed, ServiceState::kIdle},
                                  std::chrono::milliseconds(200)) == ServiceState::kCalibrating) {
          stopped = WaitForSignal(signals, std::chrono::milliseconds(1), reload);
        }
        const ServiceState s = service->state();
        if (s == ServiceState::kDone) {
          const std::shared_ptr<const CalibrationDocument> candidate = service->Candidate();
          if (candidate) PrintResult(*candidate);
          reply = request(ControlCommand::kSave);
          if (protocol::IsOkReply(reply)) {
            const auto saved = reply.get<protocol::CommandReply>();
            const std::string id =
                saved.active && saved.active->id ? *saved.active->id : std::string();
            std::printf("activated %s in %s/active/\n", id.c_str(), config.state_dir.c_str());
            status = 0;
          } else {
            std::printf("not activated: %s\n", ErrorMessageOf(reply).c_str());
            // A finished calibration the gate refused has its own status, as `calibd
            // calibrate` gives it, so a script can tell it from a failure to calibrate.
            if (candidate && candidate->verdict == "fail") status = kExitVerdictFail;
          }
        } else if (s == ServiceState::kFailed) {
          const protocol::Status st = service->TypedStatus();
          const std::string why =
              st.failure && st.failure->message ? *st.failure->message : std::string("?");
          std::printf("calibration failed: %s\n", why.c_str());
        } else if (!stopped) {
          spdlog::error("--once: calibration did not finish within {} s", run.timeout_s);
        }
      }
    }
  } else {
    // `systemctl status` shows the state line, updated when it changes.
    std::string shown;
    while (!WaitForSignal(signals, std::chrono::seconds(1), reload)) {
      const protocol::Status st = service->TypedStatus();
      std::string line =
          st.state.value_or("?") + ", " +
          std::to_string(st.capture ? st.capture->kept.value_or(0) : 0) + " views kept, camera " +
          (st.camera && st.camera->connected.value_or(false) ? "connected" : "not connected");
      if (st.active) line += ", active " + st.active->id.value_or("?");
      if (line != shown) NotifyStatus(shown = line);
    }
  }

  NotifyStopping();
  const auto t0 = std::chrono::steady_clock::now();
  service->Shutdown();
  server_ptr.store(nullptr);
  server->Stop();
  http_ptr.store(nullptr);
  if (http) http->Stop();
  // Last, so the broker sees the final state; then offline.
  telemetry_ptr.store(nullptr);
  svc->SetMqttStatusSource(nullptr);
  if (mqtt) mqtt->Stop();
  spdlog::info("stopped in {:.2f} s",
               std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  std::fflush(stdout);
  return status;
}

}  // namespace calibd
