# Driver tests that need no network: pixel conversion, replay, option validation.
calibd_add_tests(LABEL unit TIMEOUT 300 LIBS calibd_drivers TESTS
  aravis_options_test
  pixel_conversion_test
  replay_source_test
)

# Tests against Aravis's in-process fake GigE Vision camera on 127.0.0.1. Only one fake camera
# can listen on an address at a time, so these never run in parallel with each other.
calibd_add_tests(LABEL integration TIMEOUT 900 DIR ${CMAKE_CURRENT_SOURCE_DIR}/fakecam
                 LIBS calibd_drivers calibd_commands TESTS aravis_source_test record_command_test
                 PROPERTIES RESOURCE_LOCK fakecam)

# The service runs unprivileged, where Aravis cannot open a packet socket and every frame goes
# through the socket receive buffer. When the suite runs as root, run the cases that depend on
# it once more as user nobody: a packet socket allowed but not permitted (the fallback), and
# frames completed through the receive buffer under packet loss. (The other streaming cases
# test calibd's logic above the socket: skipped frames, incomplete ones.) When the suite does
# not run as root, every test above already is that case.
find_program(CALIBD_SETPRIV setpriv)
if(CALIBD_SETPRIV AND TARGET fakecam_aravis_source_test)
  add_test(NAME fakecam.UnprivilegedStreaming
           COMMAND sh -c "if [ \"$(id -u)\" != 0 ]; then echo 'not root: the other fakecam tests run unprivileged already'; exit 77; fi; exec ${CALIBD_SETPRIV} --reuid=65534 --regid=65534 --clear-groups \"$0\" '--gtest_filter=PacketSocket/*/Allowed:Loss/*/PointOnePercent'"
                   $<TARGET_FILE:fakecam_aravis_source_test>)
  set_tests_properties(fakecam.UnprivilegedStreaming PROPERTIES RESOURCE_LOCK fakecam
                       SKIP_RETURN_CODE 77 LABELS integration TIMEOUT 900
                       COST ${CALIBD_TEST_COST_integration})
endif()
