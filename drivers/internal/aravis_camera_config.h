// Configuring a camera through Aravis: the steps AravisSource::Open() and reconnection take
// (open by id, read the identity, check and apply the options, create the stream). Private to
// the drivers (it includes arv.h); drivers/aravis_camera.cpp implements it.
#pragma once

#include <mutex>
#include <string>

#include <arv.h>

#include "core/frame.h"
#include "drivers/aravis_camera.h"
#include "drivers/aravis_options.h"

namespace calibd::internal {

// Aravis's device list is process-global state; discovery from two sources at once would race.
std::mutex& DiscoveryMutex();

// Takes the message out of a GError (and frees it); empty when there was none.
std::string TakeError(GError** error);

// "%g".
std::string FormatDouble(double value);

PixelFormat FromArvPixelFormat(ArvPixelFormat format);

// Opens the camera named `id` (IPv4 address, serial, or device id). `list_on_failure` adds
// the cameras that answer discovery to the error (one more second of discovery).
Status OpenCamera(const std::string& id, ArvCamera** camera, bool list_on_failure);

Status ReadIdentity(ArvCamera* camera, CameraIdentity* identity);

// True when the camera has no Gain feature in dB (only GainRaw).
bool GainIsRaw(ArvCamera* camera);

// Checks `options` against the camera and applies them. Fills *settings with what is in
// effect afterwards.
Status Configure(ArvCamera* camera, const AravisSourceOptions& options,
                 const CameraIdentity& identity, AravisSettings* settings);

// Creates the stream with its buffer pool and the socket settings.
Status CreateStream(ArvCamera* camera, const AravisSourceOptions& options, AravisSettings* settings,
                    ArvStream** stream);

}  // namespace calibd::internal
