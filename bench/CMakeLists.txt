# Benchmarks (Google Benchmark). Each bench/*_bench.cpp is one executable; run them by hand or
# with `cmake --build build --target bench` (see README for the figures).
file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_bench.cpp)
set(libs calibd_core calibd_daemon)
include_directories(${PROJECT_SOURCE_DIR})
if(TARGET calibd_render)
  list(APPEND libs calibd_render)
endif()
foreach(src ${sources})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE ${libs} benchmark::benchmark)
  target_compile_definitions(${name} PRIVATE CALIBD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                             CALIBD_BINARY_DIR="${PROJECT_BINARY_DIR}")
endforeach()
