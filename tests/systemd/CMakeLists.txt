# The shipped units: systemd-analyze verify/security, and the daemon's sd_notify protocol.
calibd_add_tests(LABEL integration TIMEOUT 600 LIBS calibd_daemon TESTS units_test)
