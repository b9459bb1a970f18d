#include "drivers/fake_gige_camera.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <ifaddrs.h>
#include <netinet/in.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <mutex>

#include <arv.h>

namespace calibd {

struct FakeGigeCamera::Impl {
  FakeGigeCameraOptions options;
  int lock_fd = -1;         // the address's lock, exclusive
  int shared_lock_fd = -1;  // the default address's lock, shared (another address only)
  ArvGvFakeCamera* camera = nullptr;
  mutable std::mutex mutex;  // guards images, loss_ratio
  std::vector<cv::Mat> images;
  double loss_ratio = 0.0;
  std::atomic<uint64_t> num_filled{0};
  std::atomic<uint64_t> num_image_filled{0};

  // Runs on the fake camera's streaming thread.
  static void Fill(ArvBuffer* buffer, void* data, guint32, guint32, ArvPixelFormat format) {
    Impl& m = *static_cast<Impl*>(data);
    // The buffer is empty when the fill pattern runs (arv_buffer_get_data reports size 0), but
    // allocated for the current payload: width x height x bytes per pixel.
    size_t unused = 0;
    auto* bytes = static_cast<uint8_t*>(const_cast<void*>(arv_buffer_get_data(buffer, &unused)));
    const int width = arv_buffer_get_image_width(buffer);
    const int height = arv_buffer_get_image_height(buffer);
    if (bytes == nullptr || width <= 0 || height <= 0) return;
    const size_t size =
        static_cast<size_t>(width) * height * (ARV_PIXEL_FORMAT_BIT_PER_PIXEL(format) / 8);
    const uint64_t k = m.num_filled.fetch_add(1);
    {
      std::lock_guard lock(m.mutex);
      if (!m.images.empty()) {
        const cv::Mat& image = m.images[k % m.images.size()];
        if (image.isContinuous() && image.total() * image.elemSize() == size) {
          std::memcpy(bytes, image.data, size);
          m.num_image_filled.fetch_add(1);
          return;
        }
      }
    }
    for (size_t i = 0; i < size; ++i) {
      bytes[i] = static_cast<uint8_t>(k + i % width + i / width);
    }
  }
};

namespace {

constexpr const char* kDefaultAddress = "127.0.0.1";
constexpr const char* kDefaultLockPath = "/tmp/calibd-fakecam.lock";

// Opens (creating) a lock file and waits for the lock; -1 when it cannot be opened.
int TakeLock(const std::string& path, int operation) {
  // 0666 so that a test run as another user (the unprivileged run) can take it too.
  const mode_t old_mask = umask(0);
  const int fd = open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0666);
  umask(old_mask);
  if (fd >= 0) {
    while (flock(fd, operation) != 0 && errno == EINTR) {
    }
  }
  return fd;
}

// Whether an interface has this IPv4 address (or is named so: Aravis accepts both).
bool HasInterfaceAddress(const std::string& address) {
  ifaddrs* list = nullptr;
  if (getifaddrs(&list) != 0) return true;  // cannot tell: do not claim it is missing
  bool found = false;
  for (ifaddrs* i = list; i != nullptr && !found; i = i->ifa_next) {
    if (i->ifa_name != nullptr && address == i->ifa_name) found = true;
    if (i->ifa_addr == nullptr || i->ifa_addr->sa_family != AF_INET) continue;
    char text[INET_ADDRSTRLEN] = {};
    const auto* in = reinterpret_cast<const sockaddr_in*>(i->ifa_addr);
    if (inet_ntop(AF_INET, &in->sin_addr, text, sizeof(text)) && address == text) found = true;
  }
  freeifaddrs(list);
  return found;
}

}  // namespace

FakeGigeCamera::FakeGigeCamera(FakeGigeCameraOptions options) : impl_(std::make_unique<Impl>()) {
  impl_->options = std::move(options);
  const std::string& address = impl_->options.address;
  if (address == kDefaultAddress) {
    impl_->lock_fd = TakeLock(kDefaultLockPath, LOCK_EX);
  } else {
    // The shared lock first, always in this order, so two cameras never wait for each other.
    impl_->shared_lock_fd = TakeLock(kDefaultLockPath, LOCK_SH);
    impl_->lock_fd = TakeLock("/tmp/calibd-fakecam-" + address + ".lock", LOCK_EX);
  }
}

FakeGigeCamera::~FakeGigeCamera() {
  Unplug();
  if (impl_->lock_fd >= 0) close(impl_->lock_fd);  // releases the lock
  if (impl_->shared_lock_fd >= 0) close(impl_->shared_lock_fd);
}

Status FakeGigeCamera::Plug() {
  Impl& m = *impl_;
  if (m.camera) return Status::Ok();
  m.camera = m.options.genicam_xml_path.empty()
                 ? arv_gv_fake_camera_new(m.options.address.c_str(), m.options.serial.c_str())
                 : arv_gv_fake_camera_new_full(m.options.address.c_str(), m.options.serial.c_str(),
                                               m.options.genicam_xml_path.c_str());
  if (m.camera == nullptr || !arv_gv_fake_camera_is_running(m.camera)) {
    if (m.camera) g_object_unref(m.camera);
    m.camera = nullptr;
    // Aravis looks the interface up by address: say which of the two causes it is.
    const std::string why =
        HasInterfaceAddress(m.options.address)
            ? "another fake camera or GigE Vision application uses it?"
            : "no network interface has this address; on loopback add it, e.g. 'ip addr add " +
                  m.options.address + "/8 dev lo'";
    return Status::Error("fake camera: cannot listen on " + m.options.address + " (" + why + ")");
  }
  ArvFakeCamera* fake = arv_gv_fake_camera_get_fake_camera(m.camera);
  arv_fake_camera_write_register(fake, ARV_FAKE_CAMERA_REGISTER_SENSOR_WIDTH,
                                 m.options.sensor_width);
  arv_fake_camera_write_register(fake, ARV_FAKE_CAMERA_REGISTER_SENSOR_HEIGHT,
                                 m.options.sensor_height);
  arv_fake_camera_set_fill_pattern(fake, &Impl::Fill, &m);
  double ratio;
  {
    std::lock_guard lock(m.mutex);
    ratio = m.loss_ratio;
  }
  g_object_set(m.camera, "gvsp-lost-ratio", ratio, nullptr);
  return Status::Ok();
}

void FakeGigeCamera::Unplug() {
  if (impl_->camera == nullptr) return;
  g_object_unref(impl_->camera);
  impl_->camera = nullptr;
}

bool FakeGigeCamera::IsPlugged() const { return impl_->camera != nullptr; }

void FakeGigeCamera::SetImages(std::vector<cv::Mat> images) {
  std::lock_guard lock(impl_->mutex);
  impl_->images = std::move(images);
}

void FakeGigeCamera::SetPacketLossRatio(double ratio) {
  {
    std::lock_guard lock(impl_->mutex);
    impl_->loss_ratio = ratio;
  }
  if (impl_->camera) g_object_set(impl_->camera, "gvsp-lost-ratio", ratio, nullptr);
}

uint64_t FakeGigeCamera::NumFramesFilled() const { return impl_->num_filled.load(); }
uint64_t FakeGigeCamera::NumImageFramesFilled() const { return impl_->num_image_filled.load(); }

FakeGigeCameraRegisters FakeGigeCamera::Registers() const {
  FakeGigeCameraRegisters r;
  if (impl_->camera == nullptr) return r;
  ArvFakeCamera* fake = arv_gv_fake_camera_get_fake_camera(impl_->camera);
  auto read = [&](guint32 address) {
    guint32 value = 0;
    arv_fake_camera_read_register(fake, address, &value);
    return value;
  };
  r.width = static_cast<int>(read(ARV_FAKE_CAMERA_REGISTER_WIDTH));
  r.height = static_cast<int>(read(ARV_FAKE_CAMERA_REGISTER_HEIGHT));
  r.offset_x = static_cast<int>(read(ARV_FAKE_CAMERA_REGISTER_X_OFFSET));
  r.offset_y = static_cast<int>(read(ARV_FAKE_CAMERA_REGISTER_Y_OFFSET));
  r.pixel_format = read(ARV_FAKE_CAMERA_REGISTER_PIXEL_FORMAT);
  r.frame_period_us = read(ARV_FAKE_CAMERA_REGISTER_ACQUISITION_FRAME_PERIOD_US);
  r.exposure_us = read(ARV_FAKE_CAMERA_REGISTER_EXPOSURE_TIME_US);
  r.gain_raw = read(ARV_FAKE_CAMERA_REGISTER_GAIN_RAW);
  r.trigger_mode = read(ARV_FAKE_CAMERA_REGISTER_TRIGGER_MODE);
  return r;
}

std::string FakeGigeCamera::BuiltInGenicamXml() {
  ArvFakeCamera* fake = arv_fake_camera_new("calibd-xml");
  size_t size = 0;
  const char* xml = arv_fake_camera_get_genicam_xml(fake, &size);
  std::string text = xml ? std::string(xml, size) : std::string();
  g_object_unref(fake);
  return text;
}

}  // namespace calibd
