// Crash-safe file replacement: a reader, or a process killed at any instant, sees either the
// old file or the new one, never a partial one.
#pragma once

#include <sys/types.h>

#include <functional>
#include <string>

namespace calibd {

// Writes `content` to `path` atomically: a temporary file in the same directory, fsync,
// rename over `path`, fsync of the directory. Returns false with *error naming the path and
// the system error; the temporary file is removed on failure.
bool WriteFileAtomically(const std::string& path, const std::string& content, std::string* error);
// The same with the file's permission bits (0644 above, narrowed by the umask), set exactly
// (fchmod) on the temporary file before any content is written, e.g. 0640 for a secret.
bool WriteFileAtomically(const std::string& path, const std::string& content, mode_t mode,
                         std::string* error);

// As above, for content produced by a writer that needs a file name (e.g. cv::FileStorage):
// `write(temporary_path)` must create the file and return false with *error on failure. The
// temporary name keeps `path`'s extension, so format-by-extension writers work.
bool WriteFileAtomicallyWith(
    const std::string& path,
    const std::function<bool(const std::string& temporary_path, std::string* error)>& write,
    std::string* error);

}  // namespace calibd
