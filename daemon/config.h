// The daemon's configuration: one JSON file per camera (`calibd run --config FILE`), parsed
// and checked completely before anything is opened. config/README.md documents every key;
// config/manta_g201.json and config/replay.json are working examples.
//
// Strictness: an unknown key, a duplicate key, a value of the wrong JSON type, an out-of-range
// value or a missing required key is an error naming its key path ("camera.fps = -3: must be
// > 0", "board.cols: expected an integer, got string"). Every problem in the file is reported
// at once, so an operator fixes a file in one round. `calibd run` prints the errors and exits
// with ConfigExitStatus() == 78 (EX_CONFIG, sysexits.h), which systemd's unit can treat as "do
// not restart" (RestartPreventExitStatus=78).
//
// Keys and types come from each section's struct, through its VisitFields() (written once,
// beside the struct: core/internal/fields.h), which also gives ConfigToJson its keys; enum
// values are checked against the enum's name table. Range rules come from the option structs'
// own Validate() (AravisSourceOptions, ReplaySourceOptions, BoardSpec, CalibrationOptions,
// CaptureSchedulerOptions), re-worded under the config's key path,
// plus the config's own rules (a key given in the file must carry a real value: the
// drivers' "<= 0 = keep the camera's value" sentinels are written by leaving the key out).
//
// Relative paths (camera.path, control.socket, state_dir) are resolved against the folder
// holding the configuration file, so a config works whatever the daemon's working directory
// (systemd starts services in /).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/board.h"
#include "core/calibration.h"
#include "core/capture_scheduler.h"
#include "core/charuco_board.h"
#include "core/internal/enum_names.h"
#include "core/internal/fields.h"
#include "drivers/aravis_options.h"
#include "drivers/replay_options.h"

namespace calibd {

// The scheduler's options from the config's `capture` object, strictly: every unknown key,
// wrong type and out-of-range value is one error naming "capture.<key>". ParseConfig applies
// it; exposed for the tests.
std::vector<std::string> ParseCaptureOptions(const nlohmann::json& capture,
                                             CaptureSchedulerOptions* options);

// sysexits.h EX_CONFIG: the exit status of `calibd run` for a configuration it refuses.
inline constexpr int kExitConfigError = 78;

struct CameraConfig {
  enum class Source {
    kAravis,  // a GigE Vision camera: `aravis` is in force
    kReplay,  // recorded images: `replay` is in force
  };
  Source source = Source::kReplay;
  AravisSourceOptions aravis;  // camera.id maps to aravis.camera
  // The config's default pacing is kFixedRate (a stand-in for a camera), not the struct's
  // kAsFastAsPossible.
  ReplaySourceOptions replay;
};
inline constexpr internal::EnumName<CameraConfig::Source> kCameraSourceNames[] = {
    {CameraConfig::Source::kAravis, "aravis"}, {CameraConfig::Source::kReplay, "replay"}};
CALIBD_ENUM_JSON(CameraConfig::Source, kCameraSourceNames)
const char* CameraSourceName(CameraConfig::Source source);  // "aravis" / "replay"

struct ControlConfig {
  // Unix stream socket path (absolute after resolution); shorter than 108 bytes (sun_path).
  std::string socket;
  // Peers allowed to run mutating commands besides root and the daemon's own user: by uid,
  // or by group (the peer's primary gid or one of its supplementary groups, SO_PEERGROUPS).
  // Empty = nobody else. These peers and root are the "privileged" ones below.
  std::vector<uint32_t> allow_uids;
  std::vector<uint32_t> allow_gids;
  // Connection limits (daemon/control_server.h, "Connection limits"): connections served at
  // once, in [1, 4096]; of those, connections one unprivileged uid may hold, in [1, 4096]; and
  // slots kept for privileged peers, in [0, max_clients - 1].
  int max_clients = 128;
  int max_clients_per_uid = 32;
  int reserved_privileged = 8;
  // Seconds after which an unprivileged connection that is not subscribed and sends no
  // request (and takes none of its output) is closed; 0 = never. In [0, 86400].
  double idle_timeout_s = 60.0;
};
CALIBD_FIELDS(ControlConfig, socket, allow_uids, allow_gids, max_clients, max_clients_per_uid,
              reserved_privileged, idle_timeout_s)

struct LogConfig {
  // spdlog level name: trace, debug, info, warn, error, critical, off.
  std::string level = "info";
};
CALIBD_FIELDS(LogConfig, level)

// Verification of the active calibration (core/verification.h): how many fresh views a
// `verify` collects, and how often the daemon verifies on its own whenever the board is in
// view while it is idle (0 = only on request).
struct VerifyConfig {
  double every_s = 0.0;
  int views = 5;
};
CALIBD_FIELDS(VerifyConfig, every_s, views)

// The state directory's retention (daemon/state_store.h): how many intact calibrations
// history/ keeps, the active one included (never removed). In [1, 10000], default 100.
struct StateConfig {
  int history_keep = 100;
};
CALIBD_FIELDS(StateConfig, history_keep)

// The HTTP server (daemon/http_server.h): off unless `http.listen` is given. A non-loopback
// address serves the page and the API to the network: only when written so.
struct HttpConfig {
  // "127.0.0.1:8090", "[::1]:8090" (numeric; port 0 = any free port); empty = off.
  std::string listen;
  // Connections at once, in [1, 1024]; from one client address, in [1, max_connections].
  int max_connections = 64;
  int max_connections_per_address = 16;
  // Event streams (pages open) at once, in [1, 256].
  int max_subscribers = 16;
  // A connection that sends or takes nothing for this long is closed, s; in [1, 3600].
  int connection_timeout_s = 10;
};
CALIBD_FIELDS(HttpConfig, listen, max_connections, max_connections_per_address, max_subscribers,
              connection_timeout_s)

// MQTT publishing to the site's broker (daemon/mqtt_publisher.h): off unless `mqtt.host` is
// given. Topics under topic_prefix (README "MQTT"); the broker's last will marks the daemon
// offline when it dies.
struct MqttTlsConfig {
  // PEM files (absolute after resolution). ca_file is required for TLS; cert_file and key_file
  // (a client certificate) go together.
  std::string ca_file;
  std::string cert_file;
  std::string key_file;
};
CALIBD_FIELDS(MqttTlsConfig, ca_file, cert_file, key_file)

struct MqttConfig {
  // The broker: a host name or a numeric address; empty = off.
  std::string host;
  int port = 1883;  // in [1, 65535]
  // The MQTT client id; empty = "calibd-<instance>" (the config file's name without .json).
  std::string client_id;
  // Every topic's prefix, without a trailing '/' and without '+' or '#'; empty =
  // "calibd/<instance>".
  std::string topic_prefix;
  // Credentials: the user name, and a file holding the password (its first line; absolute
  // after resolution). Both or neither.
  std::string username;
  std::string password_file;
  // TLS when tls.ca_file is given.
  MqttTlsConfig tls;
  // The MQTT keep-alive, s, in [5, 3600]: the broker declares the daemon offline (its last
  // will) after 1.5 of these without a packet.
  int keepalive_s = 30;
  // The QoS of every message, 0, 1 or 2.
  int qos = 1;
  // <prefix>/status every this many seconds, in [1, 3600].
  double status_every_s = 10.0;
  // Accept commands on <prefix>/cmd (replies on <prefix>/reply): the broker's ACLs are then
  // the access control. Off by default.
  bool commands = false;
};
CALIBD_FIELDS(MqttConfig, host, port, client_id, topic_prefix, username, password_file, tls,
              keepalive_s, qos, status_every_s, commands)

struct Config {
  CameraConfig camera;
  // The calibration target, the config's `board`: a chessboard (`type` absent, the default, or
  // "chessboard": cols, rows, square_mm, each optional with BoardSpec's defaults) or a ChArUco
  // board (`type` "charuco": squares_x, squares_y, square_mm, marker_mm and dictionary, all
  // required, and layout, default "opencv_4.6"; checked by CharucoBoardSpec::Validate()).
  // `board` is the chessboard, or the ChArUco board's ChessboardEquivalent() (the grid of its
  // corners, which the scheduler's coverage and the calibration use); `charuco` is set only
  // for a ChArUco board.
  BoardSpec board;
  std::optional<CharucoBoardSpec> charuco;
  // The capture scheduler's options as written (an object; empty when absent), for
  // ConfigToJson.
  nlohmann::json capture = nlohmann::json::object();
  // The same, checked and with defaults filled in (ParseCaptureOptions): what the daemon uses.
  CaptureSchedulerOptions capture_options;
  CalibrationOptions calibration;
  // calibration.model "auto" (the default, except for the paper method): every calibration
  // chooses its lens model by evidence (CalibrateSelectingModel, core/model_selection.h);
  // false: it fits calibration.model.
  bool select_model = true;
  ControlConfig control;
  // Folder for the capture session, candidates, the active calibration and its history
  // (absolute after resolution).
  std::string state_dir;
  StateConfig state;
  LogConfig log;
  VerifyConfig verify;
  HttpConfig http;
  MqttConfig mqtt;
  // The instance's name: the configuration file's name without its extension (calibd@cam0
  // reads cam0.json: "cam0"), for MQTT's defaults. "calibd" when unknown.
  std::string instance = "calibd";
};

struct ConfigLoadResult {
  Config config;  // meaningful only when errors is empty
  // Every problem, one line each: unknown top-level keys, then section by section (camera,
  // board, calibration, control, state_dir, log); empty when the file is valid.
  std::vector<std::string> errors;
  bool ok() const { return errors.empty(); }
};

// "chessboard" or "charuco": the config's board.type.
const char* BoardTypeName(const Config& config);

// Reads and checks the file. An unreadable file is one error naming the path and the system
// error, and so is anything but a regular file (a FIFO is refused, not waited on) and a file
// larger than kMaxConfigBytes; invalid JSON is one error "PATH:LINE:COLUMN: invalid JSON:
// <what>". Relative paths inside are resolved against the file's folder.
inline constexpr uintmax_t kMaxConfigBytes = 1 << 20;
ConfigLoadResult LoadConfig(const std::string& path);

// As LoadConfig() on `text`; `name` is used in parse errors, `base_dir` resolves relative
// paths (empty = leave them as written).
ConfigLoadResult ParseConfig(const std::string& text, const std::string& name,
                             const std::string& base_dir);

// "" when `prefix` can begin every topic the daemon publishes (mqtt.topic_prefix), else the
// rule it breaks.
std::string MqttTopicPrefixProblem(const std::string& prefix);

// 0 when `errors` is empty, else kExitConfigError.
int ConfigExitStatus(const std::vector<std::string>& errors);

// The configuration as JSON in the file's format (every key, defaults filled in, paths as
// resolved): what `calibd run` logs at start and what a status reply can quote.
nlohmann::json ConfigToJson(const Config& config);

}  // namespace calibd
