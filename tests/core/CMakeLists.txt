# Core tests may use the renderer (tools/) for ground truth and the runtime's thread pool as a
# multi-threaded executor; core itself links neither.
set(libs calibd_core calibd_runtime calibd_render)
calibd_add_tests(LABEL unit TIMEOUT 300 LIBS ${libs} TESTS
  board_detector_test
  calibration_data_test
  calibration_document_test
  charuco_board_test
  camera_model_test
  corner_refiner_test
  enum_names_test
  export_test
  levenberg_marquardt_test
  model_comparison_test
  model_selection_test
  motion_prefilter_test
  option_checks_test
  outlier_rejection_test
  quality_gate_test
  reprojection_evaluator_test
  uncertainty_test
)
calibd_add_tests(LABEL slow TIMEOUT 900 LIBS ${libs} TESTS
  calibration_test
  capture_charuco_test
  capture_scheduler_test
  charuco_calibration_test
  charuco_detector_test
  ground_truth_accuracy_test
  lens_model_test
  qpso_test
  real_photographs_test
  report_test
  validation_test
  verification_test
)

# The rendered capture sequences: one case per sequence (a CTest fixture, so they run side by
# side and first), then the claim over the three, which reads their figures from the test
# data cache (the same executable, so the same cache stamp).
calibd_add_tests(LABEL slow TIMEOUT 900 LIBS ${libs} TESTS capture_sequence_test
  FILTER "-*OverTheSequences"
  PROPERTIES FIXTURES_SETUP capture_sequences)
set(over_the_sequences CaptureSchedulerOnRenderedSequence.KeptViewsCalibrateBetterOverTheSequences)
add_test(NAME core.${over_the_sequences}
         COMMAND core_capture_sequence_test --gtest_filter=${over_the_sequences})
set_tests_properties(core.${over_the_sequences} PROPERTIES
  LABELS slow TIMEOUT 900 FIXTURES_REQUIRED capture_sequences COST ${CALIBD_TEST_COST_slow})
