# The installed CMake package, as another project sees it (integration: installs the build
# and configures and builds a project of its own).
add_test(NAME package.ConsumerBuildsAgainstTheInstalledPackageAndCalibrates
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/consumer_test.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(package.ConsumerBuildsAgainstTheInstalledPackageAndCalibrates PROPERTIES
                     LABELS integration TIMEOUT 600 COST ${CALIBD_TEST_COST_slow})
