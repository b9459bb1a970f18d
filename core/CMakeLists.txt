# core: the pure library. std, Eigen, OpenCV and nlohmann-json only; no sockets, Aravis,
# systemd, logging sinks or threads of its own. Installed with its headers and an exported
# CMake package (find_package(calibd) -> calibd::core), see cmake/calibdConfig.cmake.in.
set(CALIBD_CORE_SOURCES
  board.cpp
  board_detector.cpp
  calibration.cpp
  calibration_data.cpp
  calibration_document.cpp
  camera_model.cpp
  capture_guidance.cpp
  capture_scheduler.cpp
  capture_session.cpp
  charuco_board.cpp
  charuco_detector.cpp
  corner_refiner.cpp
  export.cpp
  levenberg_marquardt.cpp
  model_comparison.cpp
  model_selection.cpp
  motion_prefilter.cpp
  outlier_rejection.cpp
  printable_target.cpp
  qpso.cpp
  quality_gate.cpp
  report.cpp
  reprojection_evaluator.cpp
  uncertainty.cpp
  validation.cpp
  verification.cpp
  view_descriptor.cpp
  zhang.cpp
)
set(CALIBD_CORE_HEADERS
  board.h
  board_detector.h
  calibration.h
  calibration_data.h
  calibration_document.h
  camera_model.h
  capture_guidance.h
  capture_scheduler.h
  charuco_board.h
  charuco_detector.h
  corner_refiner.h
  executor.h
  export.h
  frame.h
  internal/enum_names.h
  internal/fields.h
  internal/option_checks.h
  internal/projection_jacobian.h
  internal/test_functions.h
  levenberg_marquardt.h
  model_comparison.h
  model_selection.h
  motion_prefilter.h
  outlier_rejection.h
  printable_target.h
  qpso.h
  quality_gate.h
  report.h
  reprojection_evaluator.h
  uncertainty.h
  validation.h
  verification.h
  view_descriptor.h
  zhang.h
)
add_library(calibd_core STATIC ${CALIBD_CORE_SOURCES})
add_library(calibd::core ALIAS calibd_core)
set_target_properties(calibd_core PROPERTIES EXPORT_NAME core POSITION_INDEPENDENT_CODE ON)
target_compile_options(calibd_core PRIVATE ${CALIBD_WARNINGS})
# Headers include each other as "core/x.h": the source root in the tree, include/calibd
# when installed.
target_include_directories(calibd_core PUBLIC $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}>
                                              $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/calibd>)
target_include_directories(calibd_core SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
# Public headers use cv::Mat, Eigen and nlohmann::json types, so all three are PUBLIC.
target_link_libraries(calibd_core PUBLIC ${OpenCV_LIBS} Eigen3::Eigen nlohmann_json::nlohmann_json)

install(TARGETS calibd_core EXPORT calibdTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
foreach(header ${CALIBD_CORE_HEADERS})
  get_filename_component(dir ${header} DIRECTORY)
  install(FILES ${header} DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/calibd/core/${dir})
endforeach()
