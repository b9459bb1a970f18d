#include "drivers/aravis_source.h"

#include <pthread.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <mutex>
#include <thread>

#include <arv.h>

#include "drivers/internal/aravis_camera_config.h"
#include "drivers/internal/aravis_release.h"

namespace calibd {
namespace {

using Clock = std::chrono::steady_clock;
using internal::Configure;
using internal::Connection;
using internal::CreateStream;
using internal::DeleteLostFlag;
using internal::FormatDouble;
using internal::FromArvPixelFormat;
using internal::LostFlag;
using internal::OnControlLost;
using internal::OpenCamera;
using internal::ReadIdentity;
using internal::Releaser;
using internal::TakeError;

std::string Join(const std::vector<std::string>& items, const char* separator) {
  std::string text;
  for (const auto& item : items) text += (text.empty() ? "" : separator) + item;
  return text;
}

}  // namespace

struct AravisSource::Impl {
  AravisSourceOptions options;  // as given
  AravisSourceOptions pinned;   // what reconnection applies: options with the values in effect
  Releaser& releaser = Releaser::Get();

  // Owned by the acquisition thread while it runs, by the caller otherwise.
  Connection connection;

  // Shared with the consumer; guarded by mutex.
  mutable std::mutex mutex;
  std::condition_variable frame_ready;
  SourceState state = SourceState::kClosed;
  SourceStatistics stats;
  CameraIdentity identity;
  AravisSettings settings;
  std::string last_error;
  struct SlotInfo {
    PixelFormat pixel_format = PixelFormat::kUnknown;
    PixelFormat camera_pixel_format = PixelFormat::kUnknown;
    uint64_t frame_id = 0;
    uint64_t camera_timestamp_ns = 0;
    int64_t host_timestamp_ns = 0;
  };
  std::vector<cv::Mat> slots;
  std::vector<SlotInfo> slot_info;
  std::vector<bool> slot_queued;
  std::deque<int> queue;  // slot indices, oldest first (never reallocates beyond queue_depth)

  std::jthread acquisition;
  std::atomic<int> pending_triggers{0};
  bool opened = false;  // Open() succeeded once; Start() may reconnect from then on

  // Acquisition-thread state.
  uint64_t base_underruns = 0, base_resent = 0, base_missing = 0;  // from earlier streams
  std::array<int64_t, 32> rate_ring{};
  uint64_t rate_count = 0;
  Clock::time_point last_good;
  Clock::time_point trigger_waiting_since;
  bool trigger_waiting = false;

  Status Connect(const AravisSourceOptions& with, bool list_on_failure, Connection* out,
                 CameraIdentity* id, AravisSettings* in_effect);
  void PrepareSlots(const AravisSettings& in_effect);
  void Run(std::stop_token stop);
  bool StartAcquisition();
  void HandleBuffer(ArvBuffer* buffer);
  void UpdateStreamStatistics(bool fold_into_base);
  void Disconnect(const std::string& reason);
  int FreeSlot() const;
};

Status AravisSource::Impl::Connect(const AravisSourceOptions& with, bool list_on_failure,
                                   Connection* out, CameraIdentity* id, AravisSettings* in_effect) {
  ArvCamera* camera = nullptr;
  if (Status s = OpenCamera(with.camera, &camera, list_on_failure); !s.ok()) return s;
  Status status = ReadIdentity(camera, id);
  if (status.ok()) status = Configure(camera, with, *id, in_effect);
  ArvStream* stream = nullptr;
  if (status.ok()) status = CreateStream(camera, with, in_effect, &stream);
  if (!status.ok()) {
    // Alive (it answered), but possibly slow to release: still off this thread.
    releaser.Release(Connection{camera, stream, nullptr}, false);
    return status;
  }
  out->camera = camera;
  out->stream = stream;
  out->lost = std::make_shared<std::atomic<bool>>(false);
  g_signal_connect_data(arv_camera_get_device(camera), "control-lost", G_CALLBACK(OnControlLost),
                        new LostFlag(out->lost), DeleteLostFlag, GConnectFlags(0));
  return Status::Ok();
}

void AravisSource::Impl::PrepareSlots(const AravisSettings& in_effect) {
  const PixelFormat camera_format = *ParsePixelFormat(in_effect.pixel_format);
  const PixelFormat format = ConvertedPixelFormat(camera_format, options.bayer_output);
  const int num_slots = options.queue_depth + 2;  // queued + one held by the consumer + one
  std::lock_guard lock(mutex);
  slots.resize(num_slots);
  slot_info.resize(num_slots);
  slot_queued.assign(num_slots, false);
  queue.clear();
  for (auto& slot : slots) {
    // A slot the consumer still holds is left to it; a fresh one replaces it.
    if (!slot.empty() && slot.u && slot.u->refcount > 1) slot = cv::Mat();
    slot.create(in_effect.height, in_effect.width, PixelFormatCvType(format));
  }
}

int AravisSource::Impl::FreeSlot() const {
  for (size_t i = 0; i < slots.size(); ++i) {
    if (slot_queued[i]) continue;
    // The consumer's cv::Mat copies hold references; CV_XADD makes the read atomic.
    if (CV_XADD(&slots[i].u->refcount, 0) == 1) return static_cast<int>(i);
  }
  return -1;
}

bool AravisSource::Impl::StartAcquisition() {
  GError* error = nullptr;
  arv_camera_start_acquisition(connection.camera, &error);
  if (std::string e = TakeError(&error); !e.empty()) {
    Disconnect("cannot start acquisition (" + e + ")");
    return false;
  }
  last_good = Clock::now();
  trigger_waiting = false;
  std::lock_guard lock(mutex);
  state = SourceState::kStreaming;
  return true;
}

void AravisSource::Impl::HandleBuffer(ArvBuffer* buffer) {
  const ArvBufferStatus status = arv_buffer_get_status(buffer);
  if (status != ARV_BUFFER_STATUS_SUCCESS ||
      arv_buffer_get_payload_type(buffer) != ARV_BUFFER_PAYLOAD_TYPE_IMAGE) {
    std::lock_guard lock(mutex);
    ++stats.num_incomplete;
    return;
  }
  const PixelFormat camera_format = FromArvPixelFormat(arv_buffer_get_image_pixel_format(buffer));
  const int width = arv_buffer_get_image_width(buffer);
  const int height = arv_buffer_get_image_height(buffer);
  size_t size = 0;
  const void* data = arv_buffer_get_image_data(buffer, &size);
  const int type = PixelFormatCvType(camera_format);
  const bool usable = camera_format != PixelFormat::kUnknown && data != nullptr && width > 0 &&
                      height > 0 &&
                      size >= static_cast<size_t>(width) * height * CV_ELEM_SIZE(type);
  if (!usable) {
    std::lock_guard lock(mutex);
    ++stats.num_incomplete;
    return;
  }
  const int64_t now_ns = SteadyNowNs();
  last_good = Clock::now();
  trigger_waiting = false;
  int slot = -1;
  {
    std::lock_guard lock(mutex);
    ++stats.num_completed;
    rate_ring[rate_count % rate_ring.size()] = now_ns;
    ++rate_count;
    if (rate_count >= 2) {
      const uint64_t n = std::min<uint64_t>(rate_count, rate_ring.size());
      const int64_t oldest = rate_ring[(rate_count - n) % rate_ring.size()];
      if (now_ns > oldest) stats.frame_rate_hz = (n - 1) * 1e9 / (now_ns - oldest);
    }
    if (static_cast<int>(queue.size()) >= options.queue_depth) {
      // The consumer is behind: the oldest waiting frame makes room for this one.
      slot = queue.front();
      queue.pop_front();
      slot_queued[slot] = false;
      ++stats.num_skipped;
    } else {
      slot = FreeSlot();
      if (slot < 0) {
        ++stats.num_skipped;  // the consumer holds every slot
        return;
      }
    }
  }
  // Outside the lock: the slot is neither queued nor referenced by the consumer.
  const cv::Mat camera_image(height, width, type, const_cast<void*>(data));
  const PixelFormat format =
      ConvertCameraImage(camera_image, camera_format, options.bayer_output, &slots[slot]);
  std::lock_guard lock(mutex);
  SlotInfo& info = slot_info[slot];
  info.pixel_format = format;
  info.camera_pixel_format = camera_format;
  info.frame_id = arv_buffer_get_frame_id(buffer);
  info.camera_timestamp_ns = arv_buffer_get_timestamp(buffer);
  info.host_timestamp_ns = now_ns;
  slot_queued[slot] = true;
  queue.push_back(slot);
  frame_ready.notify_one();
}

void AravisSource::Impl::UpdateStreamStatistics(bool fold_into_base) {
  if (!connection.stream) return;
  guint64 completed = 0, failures = 0, underruns = 0, resent = 0, missing = 0;
  arv_stream_get_statistics(connection.stream, &completed, &failures, &underruns);
  if (ARV_IS_GV_STREAM(connection.stream)) {
    arv_gv_stream_get_statistics(ARV_GV_STREAM(connection.stream), &resent, &missing);
  }
  {
    std::lock_guard lock(mutex);
    stats.num_underruns = base_underruns + underruns;
    stats.num_resent_packets = base_resent + resent;
    stats.num_missing_packets = base_missing + missing;
  }
  if (fold_into_base) {
    base_underruns += underruns;
    base_resent += resent;
    base_missing += missing;
  }
}

void AravisSource::Impl::Disconnect(const std::string& reason) {
  UpdateStreamStatistics(/*fold_into_base=*/true);
  releaser.Release(connection, /*stop_acquisition=*/false);
  connection = Connection();
  std::lock_guard lock(mutex);
  state = SourceState::kDisconnected;
  ++stats.num_disconnects;
  last_error = reason;
}

void AravisSource::Impl::Run(std::stop_token stop) {
  pthread_setname_np(pthread_self(), "calibd-acq");  // named so profiles can tell it apart
  std::mutex sleep_mutex;
  std::condition_variable_any sleeper;
  const auto initial_backoff = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(options.reconnect_initial_backoff_s));
  const auto max_backoff = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(options.reconnect_max_backoff_s));
  const auto frame_timeout = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(options.frame_timeout_s));
  auto backoff = initial_backoff;
  bool reconnecting = !connection;
  if (connection && !StartAcquisition()) reconnecting = true;
  if (reconnecting && !connection) {
    std::lock_guard lock(mutex);
    state = SourceState::kDisconnected;
  }

  while (!stop.stop_requested()) {
    if (!connection) {
      std::unique_lock lock(sleep_mutex);
      sleeper.wait_for(lock, stop, backoff, [] { return false; });
      lock.unlock();
      if (stop.stop_requested()) break;
      CameraIdentity id;
      AravisSettings in_effect;
      Status status = Connect(pinned, /*list_on_failure=*/false, &connection, &id, &in_effect);
      if (!status.ok()) {
        std::lock_guard state_lock(mutex);
        last_error = "reconnecting: " + status.error;
        backoff = std::min(backoff * 2, max_backoff);
        continue;
      }
      PrepareSlots(in_effect);
      {
        std::lock_guard state_lock(mutex);
        identity = id;
        settings = in_effect;
      }
      if (StartAcquisition()) {
        std::lock_guard state_lock(mutex);
        ++stats.num_reconnects;
        backoff = initial_backoff;
      }
      continue;
    }

    ArvBuffer* buffer = arv_stream_timeout_pop_buffer(connection.stream, 50000);
    if (buffer) {
      HandleBuffer(buffer);
      arv_stream_push_buffer(connection.stream, buffer);
    }
    for (int n = pending_triggers.exchange(0); n > 0; --n) {
      GError* error = nullptr;
      arv_camera_software_trigger(connection.camera, &error);
      if (std::string e = TakeError(&error); !e.empty()) {
        Disconnect("software trigger failed (" + e + ")");
        break;
      }
      if (!trigger_waiting) {
        trigger_waiting = true;
        trigger_waiting_since = Clock::now();
      }
    }
    if (!connection) continue;
    UpdateStreamStatistics(false);
    const auto now = Clock::now();
    if (connection.lost->load()) {
      Disconnect("control channel lost (no heartbeat answer)");
    } else if (options.trigger == AravisSourceOptions::Trigger::kFreeRun &&
               now - last_good > frame_timeout) {
      Disconnect("no complete frame for " + FormatDouble(options.frame_timeout_s) + " s");
    } else if (options.trigger == AravisSourceOptions::Trigger::kSoftware && trigger_waiting &&
               now - trigger_waiting_since > frame_timeout) {
      Disconnect("no frame within " + FormatDouble(options.frame_timeout_s) +
                 " s of a software trigger");
    }
  }

  if (connection) {
    GError* error = nullptr;
    arv_camera_stop_acquisition(connection.camera, &error);
    g_clear_error(&error);
    UpdateStreamStatistics(false);
    // Return what the stream still holds to its input queue for the next Start().
    while (ArvBuffer* buffer = arv_stream_try_pop_buffer(connection.stream)) {
      arv_stream_push_buffer(connection.stream, buffer);
    }
  }
  std::lock_guard lock(mutex);
  state = connection ? SourceState::kOpen : SourceState::kClosed;
  queue.clear();
  std::fill(slot_queued.begin(), slot_queued.end(), false);
  frame_ready.notify_all();
}

AravisSource::AravisSource(AravisSourceOptions options) : impl_(std::make_unique<Impl>()) {
  impl_->options = std::move(options);
  impl_->pinned = impl_->options;
}

AravisSource::~AravisSource() {
  Stop();
  impl_->releaser.Release(impl_->connection, /*stop_acquisition=*/false);
  impl_->connection = Connection();
}

Status AravisSource::Open() {
  Impl& m = *impl_;
  if (m.acquisition.joinable()) return Status::Error("aravis: Open() while streaming");
  const std::vector<std::string> errors = m.options.Validate();
  if (!errors.empty()) return Status::Error(Join(errors, "; "));
  m.releaser.Release(m.connection, false);
  m.connection = Connection();
  CameraIdentity id;
  AravisSettings in_effect;
  Status status = m.Connect(m.options, /*list_on_failure=*/true, &m.connection, &id, &in_effect);
  if (!status.ok()) {
    std::lock_guard lock(m.mutex);
    m.state = SourceState::kClosed;
    m.last_error = status.error;
    return status;
  }
  {
    std::lock_guard lock(m.mutex);
    m.identity = id;
    m.settings = in_effect;
    m.stats = SourceStatistics();
    m.state = SourceState::kOpen;
    m.last_error.clear();
  }
  m.base_underruns = m.base_resent = m.base_missing = 0;
  m.rate_count = 0;
  m.opened = true;
  // Reconnection restores exactly this configuration, whatever the camera's power-up state.
  m.pinned = m.options;
  m.pinned.offset_x = in_effect.offset_x;
  m.pinned.offset_y = in_effect.offset_y;
  m.pinned.width = in_effect.width;
  m.pinned.height = in_effect.height;
  m.pinned.pixel_format = in_effect.pixel_format;
  if (in_effect.exposure_us > 0.0) m.pinned.exposure_us = in_effect.exposure_us;
  if (in_effect.gain_db >= 0.0) m.pinned.gain_db = in_effect.gain_db;
  if (in_effect.fps > 0.0) m.pinned.fps = in_effect.fps;
  m.PrepareSlots(in_effect);
  return Status::Ok();
}

Status AravisSource::Start() {
  Impl& m = *impl_;
  if (!m.opened) return Status::Error("aravis: Start() before a successful Open()");
  if (m.acquisition.joinable()) return Status::Ok();
  m.acquisition = std::jthread([&m](std::stop_token stop) { m.Run(stop); });
  return Status::Ok();
}

void AravisSource::Stop() {
  Impl& m = *impl_;
  if (!m.acquisition.joinable()) return;
  m.acquisition.request_stop();
  m.acquisition.join();
  m.acquisition = std::jthread();
}

WaitStatus AravisSource::WaitForFrame(std::chrono::milliseconds timeout, Frame* frame) {
  Impl& m = *impl_;
  std::unique_lock lock(m.mutex);
  if (!m.acquisition.joinable()) return WaitStatus::kNotStreaming;
  if (!m.frame_ready.wait_for(lock, timeout, [&] { return !m.queue.empty(); })) {
    return WaitStatus::kTimeout;
  }
  const int slot = m.queue.front();
  m.queue.pop_front();
  m.slot_queued[slot] = false;
  const Impl::SlotInfo& info = m.slot_info[slot];
  frame->image = m.slots[slot];
  frame->pixel_format = info.pixel_format;
  frame->camera_pixel_format = info.camera_pixel_format;
  frame->frame_id = info.frame_id;
  frame->camera_timestamp_ns = info.camera_timestamp_ns;
  frame->host_timestamp_ns = info.host_timestamp_ns;
  frame->exposure_us = m.settings.exposure_us;
  frame->gain_db = m.settings.gain_db;
  ++m.stats.num_delivered;
  return WaitStatus::kFrame;
}

SourceStatistics AravisSource::Statistics() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->stats;
}

SourceState AravisSource::State() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->state;
}

bool AravisSource::SoftwareTrigger() {
  Impl& m = *impl_;
  if (m.options.trigger != AravisSourceOptions::Trigger::kSoftware) return false;
  {
    std::lock_guard lock(m.mutex);
    if (m.state != SourceState::kStreaming) return false;
  }
  m.pending_triggers.fetch_add(1);
  return true;
}

CameraIdentity AravisSource::Identity() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->identity;
}

AravisSettings AravisSource::Settings() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->settings;
}

std::string AravisSource::LastError() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->last_error;
}

}  // namespace calibd
