#include "core/internal/option_checks.h"

#include <cmath>
#include <limits>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "core/board_detector.h"
#include "core/calibration.h"
#include "core/capture_scheduler.h"
#include "core/outlier_rejection.h"
#include "core/qpso.h"
#include "core/quality_gate.h"

namespace calibd {
namespace {

using ::testing::ElementsAre;
using ::testing::IsEmpty;

TEST(OptionChecks, EveryViolationIsOneLineNamingFieldValueAndRule) {
  internal::OptionChecks c("foo.");
  c.Require(true, "ok", 1.0, "never printed");
  c.Require(false, "ratio", 1e-6, "must be > 1");
  c.RequireInt(false, "count", 1000000, "must be < 10");
  c.InRange("fraction", std::numeric_limits<double>::quiet_NaN(), 0, 1, "must be in [0, 1]");
  c.InRange("inside", 0.5, 0, 1, "never printed");
  c.Add("foo.list: a line of its own");
  c.Nest("foo.", {"bar.x = 2: must be 1"});
  EXPECT_THAT(c.Take(),
              ElementsAre("foo.ratio = 1e-06: must be > 1", "foo.count = 1000000: must be < 10",
                          "foo.fraction = nan: must be in [0, 1]", "foo.list: a line of its own",
                          "foo.bar.x = 2: must be 1"));
}

TEST(OptionChecks, NumbersPrintAsTheMessagesAlwaysDid) {
  EXPECT_EQ(internal::FormatG(0.1), "0.1");
  EXPECT_EQ(internal::FormatG(1e6), "1e+06");
  EXPECT_EQ(internal::FormatG(-std::numeric_limits<double>::infinity()), "-inf");
  // Shortest round trip: reads back to the same double.
  EXPECT_EQ(internal::FormatShortest(1.781), "1.781");
  EXPECT_EQ(std::stod(internal::FormatShortest(0.1 + 0.2)), 0.1 + 0.2);
}

// The default options of every component that validates through the helper are valid, so the
// helper never reports a line on them.
TEST(OptionChecks, DefaultOptionsAreValid) {
  EXPECT_THAT(DetectorOptions().Validate(), IsEmpty());
  EXPECT_THAT(CornerRefinerOptions().Validate(), IsEmpty());
  EXPECT_THAT(CalibrationOptions().Validate(), IsEmpty());
  EXPECT_THAT(CaptureSchedulerOptions().Validate(), IsEmpty());
  EXPECT_THAT(MotionPrefilterOptions().Validate(), IsEmpty());
  EXPECT_THAT(OutlierOptions().Validate(), IsEmpty());
  EXPECT_THAT(QpsoOptions().Validate(), IsEmpty());
  EXPECT_THAT(QualityGateOptions().Validate(), IsEmpty());
}

// CalibrationOptions holds a QpsoOptions: its budget keeps the calibration's names and
// tighter range, the other QPSO rules come through under "calibration.qpso.".
TEST(OptionChecks, CalibrationOptionsNestTheQpsoRules) {
  CalibrationOptions o;
  o.qpso.max_iterations = 200000;
  o.qpso.stall_iterations = -1;
  EXPECT_THAT(o.Validate(),
              ElementsAre("calibration.iterations = 200000: must be in [1, 100000]",
                          "calibration.qpso.stall_iterations = -1: must be >= 0 (0 = off)"));
}

}  // namespace
}  // namespace calibd
