# drivers: frame sources (Aravis GigE Vision, replay). May use core's value types and Aravis;
# never the daemon. Aravis/GLib stay out of public headers (pimpl), so they link PRIVATE.
add_library(calibd_drivers STATIC
  aravis_camera.cpp
  aravis_options.cpp
  aravis_release.cpp
  aravis_source.cpp
  fake_gige_camera.cpp
  frame_source.cpp
  pixel_conversion.cpp
  replay_options.cpp
  replay_source.cpp
)
target_compile_options(calibd_drivers PRIVATE ${CALIBD_WARNINGS})
target_link_libraries(calibd_drivers PUBLIC calibd_core PRIVATE PkgConfig::ARAVIS Threads::Threads)
