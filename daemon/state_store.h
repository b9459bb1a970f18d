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
//   verification_trend.json       the daemon's verification summaries (LoadVerificationTrend)
//   http_token                    the HTTP actions' token (0640), written by `calibd run` at
//                                 each start when http.listen is set (daemon/run_command.cpp)
//   history/<id>/calibration.json one folder per activated calibration: the caller's JSON plus
//   history/<id>/calibration.yaml   "id" and "activated_at", and the caller's OpenCV YAML plus
//   history/<id>/complete           a last comment line "# calibd calibration id: <id>";
//   history/<id>/session_images/    (the views' images, when Activate was given them)
//                                   `complete` (holding the id) is written last. A folder with
//                                   its marker is never modified again (the retention removes
//                                   it whole, Open sets it aside whole when it is damaged).
//   history/index.json            the history index (below): what History() serves
//   history/<id>.damaged-<stamp>  a damaged calibration folder Open set aside, never deleted
//   active -> history/<id>        a relative symlink naming the active calibration
//   session.json.corrupt-<stamp>  a state file that could not be used (not JSON, not of its
//                                 kind, or over its size limit), set aside by its Load...()
//                                 (or, for the index, by Open), never deleted
//   session.json.other-board-<stamp>, session_images.other-board-<stamp>
//                                 a valid session of another board than the configuration's,
//                                 set aside by the daemon at start (SetSessionAside)
// Readers (calibctl, exporters, other processes) use DIR/active/calibration.json and
// DIR/active/calibration.yaml. The two change together, because `active` is switched by one
// rename(); a reader that needs the pair from the same activation while the daemon may
// activate another resolves the link once (ActiveId()) and reads both from history/<id>/.
//
// Every file read here is input: it is read only up to its kind's size limit (k*MaxBytes
// below; a larger file is set aside with an error naming its size and the limit), parsed, and
// checked through its kind's codec: a calibration (candidate, history/<id>/calibration.json)
// by CalibrationDocumentFromJson (core/calibration_document.h), a session by
// CaptureScheduler::FromSessionJson, the trend and the index by the strict readers here. A
// file that fails is renamed aside to "<name>.corrupt-<UTC stamp>" and the Load returns
// nullopt with *error naming the file, the field and where it went; the next Load then finds
// none. Nothing here throws, whatever the files hold. Writers check what readers check:
// SaveCandidate and Activate refuse a document the codec refuses, and every Save refuses
// content over its limit, so the store never writes a file it would set aside.
//
// How each write is made atomic:
//   - session.json, candidate.json, each session image, the index and each file in a history
//     folder: WriteFileAtomically
//     (runtime/atomic_file.h: a temporary ".<name>.tmp-<pid>.<ext>", fsync, rename, fsync of
//     the folder).
//   - Activate(): mkdir history/<id>; write calibration.json, calibration.yaml, then the
//     `complete` marker, each atomically; fsync history/; symlink "active.tmp-<pid>" ->
//     "history/<id>"; rename() it over `active`; fsync DIR; then the index and the retention
//     (below). A crash before the rename leaves the old active untouched and at worst an
//     unfinished folder (cleaned by the next Open); `active` only ever names a folder whose
//     marker, and so both files, are on disk.
//
// Ids: the UTC activation time to the millisecond, "20261213T181500.123Z". Ids strictly
// increase in activation order: when the clock has not moved past the newest id in history/
// (two activations in one millisecond, or the clock stepped back), the new id is that newest
// id with a suffix "-1", "-2", ... ("20261213T181500.123Z-1"); "activated_at" still records
// the clock's time. So the active calibration is always the newest intact folder, and a
// rollback to an earlier calibration is made by activating its JSON and YAML again (a new
// id), never by pointing `active` backwards.
//
// An intact calibration is a history/<id> folder with its `complete` marker, a
// calibration.json the codec accepts whose "id" is <id>, and a calibration.yaml ending in
// its id line, each within its size limit. The history index (history/index.json, schema
// "calibd.history_index/1") lists every intact calibration, newest first, with its id,
// activated_at, rms_px, verdict and the size and mtime of its two files; Activate and the
// retention rewrite it atomically, and Open checks it against the folders (one stat() per
// file) and re-reads only the folders it does not describe. A missing or unreadable index is
// set aside and rebuilt from the folders. So History() and HistorySize() read no file at
// all, however long the history.
//
// Retention (StateStoreOptions::history_keep = N): after each activation and at Open, the
// intact calibrations beyond the newest N are removed (marker first, so a removal cut short
// leaves an unfinished folder the next Open removes), except the active one, which is never
// removed. Damaged and set-aside folders are never removed.
//
// Open() recovers from a crash and from damage (the Recovery it returns says what it did, for
// the caller to log): it removes temporary files (".*.tmp-*", "active.tmp-*") left in DIR,
// history/ and history folders, and removes history folders without the `complete` marker
// that `active` does not name (a folder name that is not an id is never touched). A complete
// folder that is not intact (truncated or garbage JSON, a missing or truncated YAML), and the
// folder `active` names when it lost its marker, is damaged: it is renamed to
// history/<id>.damaged-<UTC stamp> (never deleted). Then `active` is made to name the newest
// intact calibration, by the same atomic switch as Activate: this finishes an activation
// killed between its marker and its switch (no complete calibration is ever thrown away),
// and replaces a damaged, removed or missing active calibration by the newest intact one in
// history. When no intact calibration is left, `active` is removed (the damaged folder it
// named stays, set aside) and nothing is active.
//
// Concurrency: one StateStore per state directory. Two daemons must not share a state dir:
// Open() takes an exclusive flock() on DIR/lock and refuses a second Open (from this or
// another process) with an error naming the holder's pid, until the first StateStore is
// destroyed. A child fork()ed while a StateStore is open shares its lock; the lock's file
// descriptor is close-on-exec. Active(), History() and HistorySize() take a lock of their own
// and may be called from any thread at any time (they read memory only); every other call
// must come from one thread at a time.
//
// Errors: every failure returns a value (false / nullopt) and sets *error naming the path and
// the system error (strerror), the parser's message or the field. A failed write leaves no
// partial file behind and leaves the previous state in force. Bytes from a file are never
// quoted raw in an error: they are escaped and cut to 64 bytes (EscapeForMessage). Nothing
// here logs or throws.
#pragma once

#include <chrono>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/calibration_document.h"

namespace calibd {

// Size limits per file kind, bytes: what Load...() and Open read at most. Each is far above
// what the daemon writes (a calibration of 100 views of a 30 x 20 board is about 5 MB as
// written, its session about 2 MB), so only a damaged or planted file reaches it.
inline constexpr size_t kMaxSessionBytes = 16u << 20;           // session.json
inline constexpr size_t kMaxCandidateBytes = 16u << 20;         // candidate.json
inline constexpr size_t kMaxCalibrationJsonBytes = 16u << 20;   // history/<id>/calibration.json
inline constexpr size_t kMaxCalibrationYamlBytes = 1u << 20;    // history/<id>/calibration.yaml
inline constexpr size_t kMaxVerificationTrendBytes = 4u << 20;  // verification_trend.json
inline constexpr size_t kMaxVerificationTrendEntries = 500;     // its newest summaries kept
inline constexpr size_t kMaxHistoryIndexBytes = 8u << 20;       // history/index.json

// Bounds of StateStoreOptions::history_keep (the config's state.history_keep).
inline constexpr int kMinHistoryKeep = 1;
inline constexpr int kMaxHistoryKeep = 10000;
inline constexpr int kDefaultHistoryKeep = 100;

struct StateStoreOptions {
  // The clock for ids, "activated_at" and set-aside stamps. Empty =
  // std::chrono::system_clock::now. Tests inject one to make ids collide or run backwards.
  std::function<std::chrono::system_clock::time_point()> now;
  // Retention: intact calibrations kept in history/, the active one included (which is never
  // removed, even when older ones are kept). In [kMinHistoryKeep, kMaxHistoryKeep].
  int history_keep = kDefaultHistoryKeep;

  // Every violated rule, one line each ("history_keep = 0: must be in [1, 10000]").
  std::vector<std::string> Validate() const;
};

// One activated calibration, as History() lists it. (Not "HistoryEntry": core/calibration.h
// has that name for the optimizer's per-iteration history.)
struct ActivationRecord {
  std::string id;                // folder name under history/, e.g. "20261213T181500.123Z"
  std::string activated_at;      // ISO 8601 UTC, e.g. "2026-12-13T18:15:00.123Z"
  std::optional<double> rms_px;  // the calibration JSON's top-level "rms_px"
  nlohmann::json verdict;        // its top-level "verdict" (a string); null when absent
  bool active = false;           // `active` names this one
};

class StateStore {
 public:
  // What Open() found and repaired, for the caller to log (one line per entry).
  struct Recovery {
    // Paths of leftover temporaries / unfinished folders (escaped: names come from the disk).
    std::vector<std::string> removed;
    std::string rolled_forward;  // id of an interrupted activation Open finished, or ""
    // Damaged calibrations set aside: per folder, its path, what is wrong (file and field)
    // and where it went.
    std::vector<std::string> set_aside;
    // When `active` named a damaged or missing calibration: its id, and in active_now the id
    // `active` names instead (the newest intact one; "" when none was left).
    std::string damaged_active;
    std::string active_now;
    // Why the history index was rebuilt from the folders ("" when it was in order or there
    // was no history); the old index was set aside when it existed.
    std::string index_rebuilt;
    std::vector<std::string> pruned;  // ids the retention removed
    // A retention or index write that failed (the state is usable without it; both are redone
    // at the next Open), or "".
    std::string problem;
  };

  // Opens (creating DIR and missing parents with mode 0750) the state directory `dir` and
  // recovers as described above. nullopt with *error when the options are invalid, `dir`
  // (or a parent) is not a directory or cannot be created, is not writable, is locked by
  // another StateStore, or holds a `history` that is not a folder or an `active` that is not
  // a symlink to "history/<id>".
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
  std::string VerificationTrendPath() const;                     // DIR/verification_trend.json
  std::string HistoryPath() const;                               // DIR/history
  std::string HistoryIndexPath() const;                          // DIR/history/index.json
  std::string ActiveLinkPath() const;                            // DIR/active
  std::string ActiveJsonPath() const;                            // DIR/active/calibration.json
  std::string ActiveYamlPath() const;                            // DIR/active/calibration.yaml
  std::string CalibrationJsonPath(const std::string& id) const;  // DIR/history/<id>/...json
  std::string CalibrationYamlPath(const std::string& id) const;  // DIR/history/<id>/...yaml

  // The capture session, as CaptureScheduler::SessionToJson wrote it (saved compact, since it
  // is saved often; not checked on save, which the frame path does after every kept view).
  // Load: the document, which CaptureScheduler::FromSessionJson accepts; nullopt with an
  // empty *error when there is none; nullopt with *error when it was set aside (see above).
  // Clear removes it (no error when there is none).
  bool SaveSession(const nlohmann::json& session, std::string* error);
  std::optional<nlohmann::json> LoadSession(std::string* error);
  bool ClearSession(std::string* error);  // the session images too
  // Moves the session and its images aside, never deleted: session_images/ to
  // "session_images<suffix><UTC stamp>" first, then session.json to "session.json<suffix><UTC
  // stamp>" (a crash in between leaves a session whose images are missing, which the next
  // start sets aside the same way). For a session the daemon must not resume although it is
  // valid (another board's). The paths moved to in *moved; false with *error.
  bool SetSessionAside(const std::string& suffix, std::vector<std::string>* moved,
                       std::string* error);
  // A kept view's image (encoded bytes, e.g. PNG) as DIR/session_images/<name>, atomically.
  // `name` is a plain file name ([A-Za-z0-9._-], not starting with '.'); anything else is
  // refused with an error naming it. Save the image before the session that refers to it.
  bool SaveSessionImage(const std::string& name, const std::string& bytes, std::string* error);
  std::string SessionImagesPath() const;  // DIR/session_images
  // The folder of the session images, under DIR and under each history/<id>/; the daemon
  // names a view's image "session_images/<name>", relative to either.
  static constexpr const char* kSessionImagesFolder = "session_images";

  // The latest finished calibration, pass or fail (written indented, for people): a document
  // CalibrationDocumentFromJson accepts (Save refuses any other, naming the field); the same
  // rules as the session.
  bool SaveCandidate(const nlohmann::json& candidate, std::string* error);
  std::optional<nlohmann::json> LoadCandidate(std::string* error);
  bool ClearCandidate(std::string* error);
  // The same for the daemon's typed candidate: written as to_json of it (the same bytes as
  // SaveCandidate of that JSON), read back through CalibrationDocumentFromJson.
  bool SaveCandidateDocument(const CalibrationDocument& candidate, std::string* error);
  std::optional<CalibrationDocument> LoadCandidateDocument(std::string* error);

  // The verification trend: {"schema": "calibd.verification_trend/1", "verifications":
  // [summary, ...]} (oldest first), each summary an object whose known fields have their
  // types: "verdict" (string or null), "verified_at", "calibration_id", "error", "trigger"
  // (strings), "reasons" (array), "views" (integer), "residual_rms_px", "residual_ratio",
  // "significance_sigma", "projection_rms_px" (numbers). Load returns the summaries with
  // those fields only (others dropped); same rules as the session otherwise.
  std::optional<std::vector<nlohmann::json>> LoadVerificationTrend(std::string* error);
  // Writes the trend (the newest kMaxVerificationTrendEntries of `summaries`, oldest first)
  // atomically, within kMaxVerificationTrendBytes. Refused, with *error naming the entry and
  // the field, when an entry would not pass LoadVerificationTrend's checks: the store never
  // writes a file its next Open would set aside.
  bool SaveVerificationTrend(const std::vector<nlohmann::json>& summaries, std::string* error);

  // Makes `calibration` (a JSON object CalibrationDocumentFromJson accepts; "id" and
  // "activated_at" are set, replacing any the object had) and `opencv_yaml` (the caller's
  // OpenCV FileStorage text, not empty; the store appends a comment line with the id) the
  // active calibration, keeping the previous ones in history/ (up to the retention). Returns
  // the new id. On failure the previous active calibration stays in force and the new folder
  // is removed; the one exception is a failed fsync of DIR after the switch, reported as an
  // error although `active` already names the new id (it may not survive a power loss).
  // After the switch, writing the index or applying the retention may fail: the activation
  // stands, the id is returned and *error holds a warning saying what (both are redone at
  // the next Open); so *error must be checked even when an id is returned.
  // `session_images` (plain names in DIR/session_images/) go with it into
  // history/<id>/session_images/, hard-linked (copied where the file system cannot link),
  // before the marker: the calibration's views keep their pictures after the session is
  // reset. A name that is missing or not plain fails the activation, naming it.
  std::optional<std::string> Activate(const nlohmann::json& calibration,
                                      const std::string& opencv_yaml, std::string* error,
                                      const std::vector<std::string>& session_images = {});
  // The same for a typed document (what the daemon activates): written as the codec's JSON
  // of it with "id" and "activated_at" set; Active() then holds that document.
  std::optional<std::string> Activate(const CalibrationDocument& calibration,
                                      const std::string& opencv_yaml, std::string* error,
                                      const std::vector<std::string>& session_images = {});
  std::string CalibrationFolder(const std::string& id) const;  // DIR/history/<id>

  // The active calibration as Open read it or Activate wrote it (null when nothing is active),
  // typed: no file is read, nothing is parsed. Shared, so a caller may keep it while another
  // is activated.
  std::shared_ptr<const CalibrationDocument> Active() const;
  // The id `active` names; nullopt with an empty *error when nothing was ever activated.
  std::optional<std::string> ActiveId(std::string* error) const;
  // The active calibration's JSON read from disk now (resolving the link once, checked as at
  // Open); nullopt with an empty *error when nothing is active.
  std::optional<nlohmann::json> LoadActive(std::string* error) const;
  // The active calibration's YAML text, as stored (with the id comment line).
  std::optional<std::string> LoadActiveYaml(std::string* error) const;
  // history/<id>/calibration.json, checked as at Open; an error when `id` is not an id or
  // has no complete folder. Never sets the file aside (history is only changed by Open).
  std::optional<nlohmann::json> LoadCalibration(const std::string& id, std::string* error) const;

  // Every intact calibration, newest first, from the index: no file is read.
  std::vector<ActivationRecord> History() const;
  // Their number (what `status` reports as "history").
  size_t HistorySize() const;

 private:
  struct Shared;  // the index and the active document, under their own lock

  StateStore(std::string dir, StateStoreOptions options, int lock_fd);
  std::chrono::system_clock::time_point Now() const;
  bool Recover(std::string* error);
  // Both Activate()s: `typed` is the daemon's document (written as its codec's JSON), or null
  // for a document given as JSON (written as given, and typed once, here).
  std::optional<std::string> Commit(const nlohmann::json& calibration,
                                    const CalibrationDocument* typed,
                                    const std::string& opencv_yaml, std::string* error,
                                    const std::vector<std::string>& session_images);
  // Removes the atomic-write temporaries in `folder` (and "active.tmp-*" links when
  // active_links), recording them in recovery_; *removed is set when any was. No fsync.
  bool RemoveLeftovers(const std::string& folder, bool active_links, bool* removed,
                       std::string* error);
  // *switched: the rename over `active` happened (only the fsync after it can have failed).
  bool SwitchActive(const std::string& id, bool* switched, std::string* error);
  bool SaveJson(const std::string& path, const nlohmann::json& value, int indent, size_t limit,
                std::string* error);
  // Reads `path` (up to `limit` bytes), parses it and runs `check` on it; sets a file that
  // fails aside. `kind` names the file kind in errors ("a calibration").
  std::optional<nlohmann::json> LoadFileOrSetAside(
      const std::string& path, size_t limit, const char* kind,
      const std::function<bool(const nlohmann::json&, std::string*)>& check, std::string* error);
  // Renames `path` to a free "<path><suffix><UTC stamp>[-n]" and fsyncs its folder; returns
  // the new path, or "" with *error.
  std::string SetAside(const std::string& path, const std::string& suffix, std::string* error);
  // Writes the index of shared_ atomically.
  bool WriteIndex(std::string* error);
  // Removes the intact calibrations beyond options_.history_keep (never the active one),
  // recording the ids in *pruned.
  bool ApplyRetention(std::vector<std::string>* pruned, std::string* error);
  bool RemoveFile(const std::string& path, std::string* error);

  std::string dir_;
  StateStoreOptions options_;
  int lock_fd_ = -1;
  Recovery recovery_;
  std::unique_ptr<Shared> shared_;
};

}  // namespace calibd
