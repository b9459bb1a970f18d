# systemd: the units, the sysusers.d snippet and their README, installed where systemd looks
# under the install prefix. Not built, only installed; tests/systemd checks them.
#
# The shipped units name /usr/bin/calibd and /usr/share/doc/calibd (the prefix packages use);
# the installed copies name the real install locations, so a /usr/local install starts the
# binary it installed.
include(GNUInstallDirs)

set(CALIBD_SYSTEMD_UNIT_DIR "lib/systemd/system" CACHE STRING
    "Where the systemd units are installed, relative to CMAKE_INSTALL_PREFIX (or absolute)")
set(CALIBD_SYSUSERS_DIR "lib/sysusers.d" CACHE STRING
    "Where the sysusers.d snippet is installed, relative to CMAKE_INSTALL_PREFIX (or absolute)")

foreach(unit calibd@.service calibd@.socket)
  file(READ ${CMAKE_CURRENT_SOURCE_DIR}/${unit} text)
  string(REPLACE "/usr/bin/calibd " "${CMAKE_INSTALL_FULL_BINDIR}/calibd " text "${text}")
  string(REPLACE "file:/usr/share/doc/calibd/" "file:${CMAKE_INSTALL_FULL_DOCDIR}/" text
         "${text}")
  file(GENERATE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/${unit} CONTENT "${text}")
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/${unit} DESTINATION ${CALIBD_SYSTEMD_UNIT_DIR})
endforeach()
# Re-run CMake when a unit changes, so the generated copies follow.
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS
             ${CMAKE_CURRENT_SOURCE_DIR}/calibd@.service ${CMAKE_CURRENT_SOURCE_DIR}/calibd@.socket)

install(FILES calibd.sysusers DESTINATION ${CALIBD_SYSUSERS_DIR} RENAME calibd.conf)
install(FILES README.md DESTINATION ${CMAKE_INSTALL_DOCDIR}/systemd)
