# Benchmarks (Google Benchmark). Each bench/*_bench.cpp is one executable; run them by hand or
# with `cmake --build build --target bench` (see README for the figures).
set(benchmarks
  aravis_source_bench
  calibration_bench
  capture_accuracy_bench
  capture_scheduler_bench
  control_protocol_bench
  daemon_status_bench
  detection_bench
  qpso_bench
  service_latency_bench
)
set(libs calibd_core calibd_daemon calibd_render)
foreach(name ${benchmarks})
  add_executable(${name} ${name}.cpp)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(${name} PRIVATE ${libs} benchmark::benchmark)
  target_compile_definitions(${name} PRIVATE CALIBD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                             CALIBD_BINARY_DIR="${PROJECT_BINARY_DIR}")
endforeach()

# The four-camera benchmark's rig (bench/four_cameras_bench.py): one fake GigE Vision camera
# per process, serving a replay directory.
add_executable(calibd_fake_camera fake_camera_main.cpp)
target_include_directories(calibd_fake_camera PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(calibd_fake_camera PRIVATE calibd_drivers)
target_compile_options(calibd_fake_camera PRIVATE ${CALIBD_WARNINGS})
target_compile_definitions(calibd_fake_camera PRIVATE CALIBD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
