// The daemon's persistent state under its configured state directory (config `state_dir`):
// the capture session, the latest finished calibration (the "candidate"), the ACTIVE
// calibration and the history of every calibration that was ever activated. Every write is
// crash-safe: a process killed at any instant (kill -9, power loss after the fsyncs) leaves
// either the old or the new state, never a partial file and never a missing or half-written
// active calibration (tests/daemon/state_store_crash_test.cpp kills a writer at random
// instants to show it).
//
// Layout under DIR:
//   lock                          flock()ed by the StateStore that has DIR open; holds its pid
//   session.json                  the capture session (kept board views), saved as it grows
//   session_images/<name>         the kept views' images (SaveSessionImage), until ClearSession
//   candidate.json                the latest finished calibration, pass or fail
//   history/<id>/calibration.json one folder per activated calibration: the caller's JSON plus
//   history/<id>/calibration.yaml   "id" and "activated_at", and the caller's OpenCV YAML plus
//   history/<id>/complete           a last comment line "# calibd calibration id: <id>";
//   history/<id>/session_images/    (the views' images, when Activate was given them)
//                                   `complete` (holding the id) is written last. A folder with
//                                   its marker is never modified again.
//   active -> history/<id>        a relative symlink naming the active calibration
//   session.json.corrupt-<stamp>  a session (or candidate) file that did not parse, set aside
//                                 by LoadSession()/LoadCandidate(), never deleted
// Readers (calibctl, exporters, other processes) use DIR/active/calibration.json and
// DIR/active/calibration.yaml. The two change together, because `active` is switched by one
// rename(); a reader that needs the pair from the same activation while the daemon may
// activate another resolves the link once (ActiveId()) and reads both from history/<id>/.
//
// How each write is made atomic:
//   - session.json, candidate.json, each session image and each file in a history folder:
//     WriteFileAtomically
//     (daemon/atomic_file.h: a temporary ".<name>.tmp-<pid>.<ext>", fsync, rename, fsync of
//     the folder).
//   - Activate(): mkdir history/<id>; write calibration.json, calibration.yaml, then the
//     `complete` marker, each atomically; fsync history/; symlink "active.tmp-<pid>" ->
//     "history/<id>"; rename() it over `active`; fsync DIR. A crash before the rename leaves
//     the old active untouched and at worst an unfinished folder (cleaned by the next Open);
//     `active` only ever names a folder whose marker, and so both files, are on disk.
//
// Ids: the UTC activation time to the millisecond, "20261213T181500.123Z". Ids strictly
// increase in activation order: when the clock has not moved past the newest id in history/
// (two activations in one millisecond, or the clock stepped back), the new id is that newest
// id with a suffix "-1", "-2", ... ("20261213T181500.123Z-1"); "activated_at" still records
// the clock's time. So the active calibration is always the newest complete folder, and a
// rollback to an earlier calibration is made by activating its JSON and YAML again (a new
// id), never by pointing `active` backwards.
//
// Open() recovers from a crash (the Recovery it returns says what it did, for the caller to
// log): it removes temporary files (".*.tmp-*", "active.tmp-*") left in DIR and in history
// folders, and removes history folders without the `complete` marker that `active` does not
// name (a folder name that is not an id is never touched). A complete folder newer than the
// active one is an activation that was killed between its marker and the switch: Open
// finishes it (switches `active` to it), so no complete calibration is ever thrown away.
//
// Concurrency: one StateStore per state directory, used from one thread at a time (no locks
// inside). Two daemons must not share a state dir: Open() takes an exclusive flock() on
// DIR/lock and refuses a second Open (from this or another process) with an error naming the
// holder's pid, until the first StateStore is destroyed. A child fork()ed while a StateStore
// is open shares its lock; the lock's file descriptor is close-on-exec.
//
// Errors: every failure returns a value (false / nullopt) and sets *error naming the path and
// the system error (strerror) or the JSON parser's message. A failed write leaves no partial
// file behind and leaves the previous state in force. Nothing here logs or throws.
#pragma once

#include <chrono>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace calibd {

struct StateStoreOptions {
  // The clock for ids and "activated_at". Empty = std::chrono::system_clock::now. Tests
  // inject one to make ids collide or run backwards.
  std::function<std::chrono::system_clock::time_point()> now;
};

// One activated calibration, as History() lists it. (Not "HistoryEntry": core/calibration.h
// has that name for the optimizer's per-iteration history.)
struct ActivationRecord {
  std::string id;                // folder name under history/, e.g. "20261213T181500.123Z"
  std::string activated_at;      // ISO 8601 UTC, e.g. "2026-12-13T18:15:00.123Z"
  std::optional<double> rms_px;  // the calibration JSON's top-level "rms_px", if a number
  nlohmann::json verdict;        // its top-level "verdict" as stored; null when absent
  bool active = false;           // `active` names this one
};

class StateStore {
 public:
  // What Open() found and repaired, for the caller to log.
  struct Recovery {
    std::vector<std::string> removed;  // paths of leftover temporaries / unfinished folders
    std::string rolled_forward;        // id of an interrupted activation Open finished, or ""
  };

  // Opens (creating DIR and missing parents with mode 0750) the state directory `dir` and
  // recovers from a crash as described above. nullopt with *error when `dir` (or a parent) is
  // not a directory or cannot be created, is not writable, is locked by another StateStore,
  // or holds a `history` that is not a folder or an `active` that is not a symlink to
  // "history/<id>".
  static std::optional<StateStore> Open(const std::string& dir, std::string* error);
  static std::optional<StateStore> Open(const std::string& dir, const StateStoreOptions& options,
                                        std::string* error);

  StateStore(StateStore&& other) noexcept;
  StateStore& operator=(StateStore&& other) noexcept;
  StateStore(const StateStore&) = delete;
  StateStore& operator=(const StateStore&) = delete;
  ~StateStore();  // releases the lock

  const std::string& dir() const { return dir_; }
  const Recovery& recovery() const { return recovery_; }

  std::string SessionPath() const;                               // DIR/session.json
  std::string CandidatePath() const;                             // DIR/candidate.json
  std::string HistoryPath() const;                               // DIR/history
  std::string ActiveLinkPath() const;                            // DIR/active
  std::string ActiveJsonPath() const;                            // DIR/active/calibration.json
  std::string ActiveYamlPath() const;                            // DIR/active/calibration.yaml
  std::string CalibrationJsonPath(const std::string& id) const;  // DIR/history/<id>/...json
  std::string CalibrationYamlPath(const std::string& id) const;  // DIR/history/<id>/...yaml

  // The capture session: any JSON the caller keeps (written compact, since it is saved
  // often). Load: nullopt with an empty *error when there is none. A file that is not JSON
  // is renamed aside to "session.json.corrupt-<UTC stamp>" (never deleted) and Load returns
  // nullopt with *error naming the file, the parse error and where it went; the next Load
  // then finds no session. Clear removes it (no error when there is none).
  bool SaveSession(const nlohmann::json& session, std::string* error);
  std::optional<nlohmann::json> LoadSession(std::string* error);
  bool ClearSession(std::string* error);  // the session images too
  // A kept view's image (encoded bytes, e.g. PNG) as DIR/session_images/<name>, atomically.
  // `name` is a plain file name ([A-Za-z0-9._-], not starting with '.'); anything else is
  // refused with an error naming it. Save the image before the session that refers to it.
  bool SaveSessionImage(const std::string& name, const std::string& bytes, std::string* error);
  std::string SessionImagesPath() const;  // DIR/session_images
  // The folder of the session images, under DIR and under each history/<id>/; the daemon
  // names a view's image "session_images/<name>", relative to either.
  static constexpr const char* kSessionImagesFolder = "session_images";

  // The latest finished calibration, pass or fail (written indented, for people); the same
  // rules as the session, the corrupt file going to "candidate.json.corrupt-<UTC stamp>".
  bool SaveCandidate(const nlohmann::json& candidate, std::string* error);
  std::optional<nlohmann::json> LoadCandidate(std::string* error);
  bool ClearCandidate(std::string* error);

  // Makes `calibration` (a JSON object; "id" and "activated_at" are set, replacing any the
  // object had) and `opencv_yaml` (the caller's OpenCV FileStorage text, not empty; the store
  // appends a comment line with the id) the active calibration, keeping the previous ones in
  // history/. Returns the new id. On failure the previous active calibration stays in force
  // and the new folder is removed; the one exception is a failed fsync of DIR after the
  // switch, reported as an error although `active` already names the new id (it may not
  // survive a power loss).
  // `session_images` (plain names in DIR/session_images/) go with it into
  // history/<id>/session_images/, hard-linked (copied where the file system cannot link),
  // before the marker: the calibration's views keep their pictures after the session is
  // reset. A name that is missing or not plain fails the activation, naming it.
  std::optional<std::string> Activate(const nlohmann::json& calibration,
                                      const std::string& opencv_yaml, std::string* error,
                                      const std::vector<std::string>& session_images = {});
  std::string CalibrationFolder(const std::string& id) const;  // DIR/history/<id>

  // The id `active` names; nullopt with an empty *error when nothing was ever activated.
  std::optional<std::string> ActiveId(std::string* error) const;
  // The active calibration's JSON (resolving the link once, and checking the JSON's "id"
  // matches); nullopt with an empty *error when nothing was ever activated.
  std::optional<nlohmann::json> LoadActive(std::string* error) const;
  // The active calibration's YAML text, as stored (with the id comment line).
  std::optional<std::string> LoadActiveYaml(std::string* error) const;
  // history/<id>/calibration.json; an error when `id` is not an id or has no complete folder.
  std::optional<nlohmann::json> LoadCalibration(const std::string& id, std::string* error) const;

  // Every complete history folder, newest first. A folder whose JSON cannot be read is left
  // out and named in *error; the readable entries are still returned, so *error must be
  // checked even when the vector is not empty. *error is cleared when all were read.
  // Parses every calibration.json (about 1 ms per 100 KB): for a count use HistorySize().
  // Nothing is ever pruned; an operator may delete folders that `active` does not name.
  std::vector<ActivationRecord> History(std::string* error) const;
  // The number of complete history folders, without reading them; 0 with *error if
  // history/ cannot be listed.
  size_t HistorySize(std::string* error) const;

 private:
  StateStore(std::string dir, StateStoreOptions options, int lock_fd);
  std::chrono::system_clock::time_point Now() const;
  bool Recover(std::string* error);
  // Removes the atomic-write temporaries in `folder` (and "active.tmp-*" links when
  // active_links), recording them in recovery_; *removed is set when any was. No fsync.
  bool RemoveLeftovers(const std::string& folder, bool active_links, bool* removed,
                       std::string* error);
  // *switched: the rename over `active` happened (only the fsync after it can have failed).
  bool SwitchActive(const std::string& id, bool* switched, std::string* error);
  bool SaveJson(const std::string& path, const nlohmann::json& value, int indent,
                std::string* error);
  std::optional<nlohmann::json> LoadJsonOrSetAside(const std::string& path, std::string* error);
  bool RemoveFile(const std::string& path, std::string* error);

  std::string dir_;
  StateStoreOptions options_;
  int lock_fd_ = -1;
  Recovery recovery_;
};

}  // namespace calibd
