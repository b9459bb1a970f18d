#include "drivers/replay_source.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <system_error>
#include <thread>

#include <opencv2/imgcodecs.hpp>

namespace calibd {
namespace {

namespace fs = std::filesystem;

struct Entry {
  std::string path;
  std::string name;  // as the folder or the manifest names it, for messages
  uint64_t frame_id = 0;
  uint64_t camera_timestamp_ns = 0;
  int64_t host_timestamp_ns = 0;
  PixelFormat pixel_format = PixelFormat::kUnknown;  // unknown: inferred from the image
  double exposure_us = std::numeric_limits<double>::quiet_NaN();
  double gain_db = std::numeric_limits<double>::quiet_NaN();
};

bool IsImageFile(const fs::path& path) {
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return std::tolower(c); });
  for (const char* known :
       {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".pnm"}) {
    if (ext == known) return true;
  }
  return false;
}

PixelFormat InferPixelFormat(const cv::Mat& image) {
  if (image.type() == CV_8UC1) return PixelFormat::kMono8;
  if (image.type() == CV_16UC1) return PixelFormat::kMono16;
  if (image.type() == CV_8UC3) return PixelFormat::kBgr8;
  return PixelFormat::kUnknown;
}

// A file name fit for a status line or a log: bytes outside printable ASCII (and the
// backslash) escaped as \xNN, at most 64 bytes, "..." when shortened.
std::string PrintableName(const std::string& name) {
  constexpr size_t kMaxBytes = 64;
  std::string out;
  for (const unsigned char c : name) {
    char piece[8] = {static_cast<char>(c), '\0'};
    if (c < 0x20 || c >= 0x7f || c == '\\') std::snprintf(piece, sizeof(piece), "\\x%02x", c);
    if (out.size() + std::char_traits<char>::length(piece) > kMaxBytes) return out + "...";
    out += piece;
  }
  return out;
}

std::string ErrnoText(int error) {
  return std::error_code(error, std::generic_category()).message();
}

const char* FileKind(mode_t mode) {
  if (S_ISFIFO(mode)) return "a FIFO";
  if (S_ISDIR(mode)) return "a directory";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  if (S_ISSOCK(mode)) return "a socket";
  return "not a plain file";
}

// Why a file of this kind and size is not read, or "" when it may be.
std::string RefusalOf(const struct stat& st, int64_t max_bytes) {
  if (!S_ISREG(st.st_mode)) return std::string("not a regular file (") + FileKind(st.st_mode) + ")";
  if (st.st_size > max_bytes) {
    return "is " + std::to_string(st.st_size) +
           " bytes, more than replay max_file_bytes = " + std::to_string(max_bytes);
  }
  return "";
}

// Reads a whole frame file without ever blocking on it: a FIFO or a device put where a frame
// was would block a plain read (cv::imread) forever, and with it the acquisition thread and
// shutdown. The path (symbolic links followed) must name a regular file of at most max_bytes;
// it is opened non-blocking (a FIFO opens at once) and checked again on the descriptor, since
// the path may have been replaced in between. On failure *why says what was wrong.
bool ReadFrameFile(const std::string& path, int64_t max_bytes, std::vector<uchar>* bytes,
                   std::string* why) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) {
    *why = "cannot be read: " + ErrnoText(errno);
    return false;
  }
  if (*why = RefusalOf(st, max_bytes); !why->empty()) return false;
  const int fd = ::open(path.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC | O_NOCTTY);
  if (fd < 0) {
    *why = "cannot be read: " + ErrnoText(errno);
    return false;
  }
  bool ok = ::fstat(fd, &st) == 0;
  if (!ok) {
    *why = "cannot be read: " + ErrnoText(errno);
  } else if (*why = RefusalOf(st, max_bytes); !why->empty()) {
    ok = false;
  }
  if (ok) {
    bytes->resize(static_cast<size_t>(st.st_size));
    size_t got = 0;
    while (got < bytes->size()) {
      const ssize_t n = ::read(fd, bytes->data() + got, bytes->size() - got);
      if (n < 0 && errno == EINTR) continue;
      if (n < 0) {
        *why = "cannot be read: " + ErrnoText(errno);
        ok = false;
        break;
      }
      if (n == 0) break;  // it shrank meanwhile: decode what there is
      got += static_cast<size_t>(n);
    }
    bytes->resize(got);
    if (ok && got == 0) {
      *why = "is empty";
      ok = false;
    }
  }
  ::close(fd);
  return ok;
}

// Decodes a frame file's bytes as cv::IMREAD_UNCHANGED does; empty with *why when it cannot.
cv::Mat DecodeFrame(const std::vector<uchar>& bytes, std::string* why) {
  cv::Mat image;
  try {
    image = cv::imdecode(bytes, cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception&) {
    image.release();  // OpenCV's message quotes internals, not the file: the reason below says it
  }
  if (image.empty()) *why = "not an image OpenCV can decode";
  return image;
}

}  // namespace

struct ReplaySource::Impl {
  ReplaySourceOptions options;
  std::vector<Entry> entries;
  bool have_timestamps = false;

  mutable std::mutex mutex;
  SourceState state = SourceState::kClosed;
  SourceStatistics stats;

  size_t next = 0;  // index into entries
  bool first_due_set = false;
  std::chrono::steady_clock::time_point next_due;
  int64_t rate_first_ns = 0, rate_last_ns = 0;
  uint64_t rate_count = 0;
  size_t unreadable_in_a_row = 0;
  // The last file decoded, as read and as decoded: a recording holds each pose for several
  // frames of one file, and decoding a PNG costs far more than reading and comparing it. A
  // frame whose bytes are the same is a copy of the decoded image (the frame's own pixels).
  std::vector<uchar> last_bytes;
  cv::Mat last_image;

  Status ReadManifest(const fs::path& manifest_path);
  std::chrono::nanoseconds IntervalBefore(size_t index) const;
};

Status ReplaySource::Impl::ReadManifest(const fs::path& manifest_path) {
  std::ifstream in(manifest_path);
  if (!in) return Status::Error("replay.path = '" + manifest_path.string() + "': cannot open");
  nlohmann::json json;
  try {
    in >> json;
  } catch (const nlohmann::json::exception& e) {
    return Status::Error("replay.path = '" + manifest_path.string() +
                         "': not a valid JSON manifest: " + e.what());
  }
  if (!json.is_object() || !json.contains("frames") || !json["frames"].is_array()) {
    return Status::Error("replay.path = '" + manifest_path.string() +
                         "': manifest must be an object with a \"frames\" array");
  }
  const fs::path folder = manifest_path.parent_path();
  have_timestamps = true;
  size_t index = 0;
  for (const auto& item : json["frames"]) {
    if (!item.is_object() || !item.contains("file") || !item["file"].is_string()) {
      return Status::Error("replay.path = '" + manifest_path.string() + "': frames[" +
                           std::to_string(index) + "] has no string \"file\"");
    }
    Entry entry;
    entry.name = item["file"].get<std::string>();
    entry.path = (folder / entry.name).string();
    entry.frame_id = item.value("frame_id", static_cast<uint64_t>(index));
    entry.camera_timestamp_ns = item.value("camera_timestamp_ns", uint64_t{0});
    entry.host_timestamp_ns = item.value("host_timestamp_ns", int64_t{0});
    if (item.contains("pixel_format") && item["pixel_format"].is_string()) {
      entry.pixel_format =
          ParsePixelFormat(item["pixel_format"].get<std::string>()).value_or(PixelFormat::kUnknown);
    }
    if (item.contains("exposure_us") && item["exposure_us"].is_number()) {
      entry.exposure_us = item["exposure_us"].get<double>();
    }
    if (item.contains("gain_db") && item["gain_db"].is_number()) {
      entry.gain_db = item["gain_db"].get<double>();
    }
    if (entry.camera_timestamp_ns == 0 && entry.host_timestamp_ns == 0) have_timestamps = false;
    entries.push_back(std::move(entry));
    ++index;
  }
  return Status::Ok();
}

std::chrono::nanoseconds ReplaySource::Impl::IntervalBefore(size_t index) const {
  const auto fixed = std::chrono::nanoseconds(static_cast<int64_t>(1e9 / options.fps));
  if (options.pacing != ReplaySourceOptions::Pacing::kRecordedTimestamps || !have_timestamps ||
      index == 0) {
    return fixed;
  }
  const Entry& a = entries[index - 1];
  const Entry& b = entries[index];
  int64_t delta = 0;
  if (a.camera_timestamp_ns != 0 && b.camera_timestamp_ns > a.camera_timestamp_ns) {
    delta = static_cast<int64_t>(b.camera_timestamp_ns - a.camera_timestamp_ns);
  } else if (b.host_timestamp_ns > a.host_timestamp_ns) {
    delta = b.host_timestamp_ns - a.host_timestamp_ns;
  } else {
    return fixed;
  }
  return std::chrono::nanoseconds(delta);
}

ReplaySource::ReplaySource(ReplaySourceOptions options) : impl_(std::make_unique<Impl>()) {
  impl_->options = std::move(options);
}

ReplaySource::~ReplaySource() = default;

Status ReplaySource::Open() {
  Impl& m = *impl_;
  const std::vector<std::string> errors = m.options.Validate();
  if (!errors.empty()) {
    std::string text;
    for (const auto& e : errors) text += (text.empty() ? "" : "; ") + e;
    return Status::Error(text);
  }
  m.entries.clear();
  std::error_code ec;
  const fs::path path(m.options.path);
  if (!fs::exists(path, ec)) {
    return Status::Error("replay.path = '" + m.options.path + "': does not exist");
  }
  if (fs::is_directory(path, ec)) {
    if (fs::exists(path / "manifest.json", ec)) {
      if (Status s = m.ReadManifest(path / "manifest.json"); !s.ok()) return s;
    } else {
      std::vector<std::string> names;
      for (const auto& item : fs::directory_iterator(path, ec)) {
        if (item.is_regular_file(ec) && IsImageFile(item.path())) {
          names.push_back(item.path().filename().string());
        }
      }
      std::sort(names.begin(), names.end());
      for (size_t i = 0; i < names.size(); ++i) {
        Entry entry;
        entry.path = (path / names[i]).string();
        entry.name = names[i];
        entry.frame_id = i;
        m.entries.push_back(std::move(entry));
      }
    }
  } else {
    if (Status s = m.ReadManifest(path); !s.ok()) return s;
  }
  if (m.entries.empty()) {
    return Status::Error("replay.path = '" + m.options.path +
                         "': holds no image files (.png .jpg .jpeg .tif .tiff .bmp .pgm .ppm "
                         ".pnm) and no manifest entries");
  }
  std::lock_guard lock(m.mutex);
  m.state = SourceState::kOpen;
  m.stats = SourceStatistics();
  m.next = 0;
  return Status::Ok();
}

Status ReplaySource::Start() {
  Impl& m = *impl_;
  std::lock_guard lock(m.mutex);
  if (m.state == SourceState::kClosed)
    return Status::Error("replay: Start() before a successful Open()");
  if (m.state == SourceState::kOpen) m.state = SourceState::kStreaming;
  m.first_due_set = false;
  return Status::Ok();
}

void ReplaySource::Stop() {
  Impl& m = *impl_;
  std::lock_guard lock(m.mutex);
  if (m.state == SourceState::kStreaming) m.state = SourceState::kOpen;
}

WaitStatus ReplaySource::WaitForFrame(std::chrono::milliseconds timeout, Frame* frame) {
  Impl& m = *impl_;
  {
    std::lock_guard lock(m.mutex);
    if (m.state == SourceState::kEnded) return WaitStatus::kEnded;
    if (m.state != SourceState::kStreaming) return WaitStatus::kNotStreaming;
  }
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (true) {
    if (m.next >= m.entries.size()) {
      if (!m.options.loop || m.unreadable_in_a_row >= m.entries.size()) {
        std::lock_guard lock(m.mutex);
        m.state = SourceState::kEnded;
        return WaitStatus::kEnded;
      }
      m.next = 0;
    }
    const bool paced = m.options.pacing != ReplaySourceOptions::Pacing::kAsFastAsPossible;
    if (paced) {
      if (!m.first_due_set) {
        m.next_due = std::chrono::steady_clock::now();
        m.first_due_set = true;
      }
      if (m.next_due > deadline) {
        std::this_thread::sleep_until(deadline);
        return WaitStatus::kTimeout;
      }
      std::this_thread::sleep_until(m.next_due);
    }
    // When the frame arrives: at its due time when paced, as a camera's frame arrives on its
    // own clock however late the consumer takes it (AravisSource stamps it on arrival, on
    // Aravis's thread); a consumer that lags then sees the recording's spacing, not its own.
    const int64_t arrived_ns =
        paced ? std::chrono::duration_cast<std::chrono::nanoseconds>(m.next_due.time_since_epoch())
                    .count()
              : SteadyNowNs();
    const Entry& entry = m.entries[m.next];
    std::string why;
    std::vector<uchar> bytes;
    cv::Mat image;
    if (ReadFrameFile(entry.path, m.options.max_file_bytes, &bytes, &why)) {
      if (!m.last_image.empty() && bytes == m.last_bytes) {
        image = m.last_image.clone();
      } else {
        image = DecodeFrame(bytes, &why);
        m.last_bytes = image.empty() ? std::vector<uchar>{} : std::move(bytes);
        m.last_image = image.empty() ? cv::Mat() : image.clone();
      }
    }
    bytes = {};
    ++m.next;
    if (paced) {
      const size_t following = m.next < m.entries.size() ? m.next : 0;
      m.next_due += following == 0
                        ? std::chrono::nanoseconds(static_cast<int64_t>(1e9 / m.options.fps))
                        : m.IntervalBefore(following);
    }
    PixelFormat format = entry.pixel_format;
    if (!image.empty() &&
        (format == PixelFormat::kUnknown || PixelFormatCvType(format) != image.type())) {
      format = InferPixelFormat(image);
    }
    if (!image.empty() && format == PixelFormat::kUnknown) {
      why = "an image of type " + cv::typeToString(image.type()) +
            ", not 8-bit grey, 16-bit grey or 8-bit BGR";
    }
    if (image.empty() || format == PixelFormat::kUnknown) {
      ++m.unreadable_in_a_row;
      std::lock_guard lock(m.mutex);
      ++m.stats.num_unreadable;
      m.stats.last_unreadable = PrintableName(entry.name) + ": " + why;
      continue;
    }
    m.unreadable_in_a_row = 0;
    frame->camera_pixel_format = format;
    if (IsBayer(format) && m.options.bayer_output != BayerOutput::kRaw) {
      cv::Mat converted;
      frame->pixel_format = ConvertCameraImage(image, format, m.options.bayer_output, &converted);
      frame->image = converted;
    } else {
      frame->pixel_format = format;
      frame->image = image;
    }
    frame->frame_id = entry.frame_id;
    frame->camera_timestamp_ns = entry.camera_timestamp_ns;
    frame->host_timestamp_ns = arrived_ns;
    frame->exposure_us = entry.exposure_us;
    frame->gain_db = entry.gain_db;
    std::lock_guard lock(m.mutex);
    ++m.stats.num_completed;
    ++m.stats.num_delivered;
    if (m.rate_count == 0) m.rate_first_ns = frame->host_timestamp_ns;
    m.rate_last_ns = frame->host_timestamp_ns;
    ++m.rate_count;
    if (m.rate_count >= 2 && m.rate_last_ns > m.rate_first_ns) {
      m.stats.frame_rate_hz = (m.rate_count - 1) * 1e9 / (m.rate_last_ns - m.rate_first_ns);
    }
    return WaitStatus::kFrame;
  }
}

SourceStatistics ReplaySource::Statistics() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->stats;
}

SourceState ReplaySource::State() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->state;
}

std::vector<std::string> ReplaySource::Files() const {
  std::vector<std::string> files;
  for (const auto& e : impl_->entries) files.push_back(e.path);
  return files;
}

}  // namespace calibd
