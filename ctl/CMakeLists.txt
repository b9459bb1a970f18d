# ctl: calibctl, the operator's client. Links the protocol and nothing else (no core, no
# daemon); `calibctl export` / `report` run `calibd export` / `calibd report`.
add_library(calibd_ctl STATIC calibctl_format.cpp)
target_compile_options(calibd_ctl PRIVATE ${CALIBD_WARNINGS})
target_link_libraries(calibd_ctl PUBLIC calibd_protocol)

add_executable(calibctl calibctl_main.cpp)
target_compile_options(calibctl PRIVATE ${CALIBD_WARNINGS})
target_link_libraries(calibctl PRIVATE calibd_ctl)
set_target_properties(calibctl PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
install(TARGETS calibctl RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
