# protocol: the control socket's wire format (newline-delimited JSON requests, replies and
# events) and a blocking client for it. Shared by the daemon and calibctl; std, POSIX sockets
# and nlohmann-json only, so calibctl links nothing else.
add_library(calibd_protocol STATIC
  control_client.cpp
  control_protocol.cpp
  replies.cpp
  status.cpp
)
target_compile_options(calibd_protocol PRIVATE ${CALIBD_WARNINGS})
target_include_directories(calibd_protocol PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(calibd_protocol PUBLIC nlohmann_json::nlohmann_json)
