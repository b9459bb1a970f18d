#include "core/internal/enum_names.h"

#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "core/board_detector.h"
#include "core/calibration.h"
#include "core/capture_scheduler.h"
#include "core/corner_refiner.h"
#include "core/levenberg_marquardt.h"
#include "core/qpso.h"

namespace calibd {
namespace {

// Every name of a table reads back to its value, by the parser and by the JSON codec, and
// the name function, the parser and the JSON agree.
template <typename Enum, std::size_t N>
void ExpectRoundTrips(const internal::EnumName<Enum> (&table)[N]) {
  for (const auto& [value, name] : table) {
    EXPECT_EQ(internal::NameOf(table, value), std::string(name));
    EXPECT_EQ(internal::ParseName(table, name), value) << name;
    EXPECT_EQ(nlohmann::json(value), name);
    EXPECT_EQ(nlohmann::json(name).get<Enum>(), value) << name;
  }
}

TEST(EnumNames, EveryCoreTableRoundTrips) {
  ExpectRoundTrips(kCalibrationMethodNames);
  ExpectRoundTrips(kCalibrationTerminationNames);
  ExpectRoundTrips(kBoundsHandlingNames);
  ExpectRoundTrips(kQpsoTerminationNames);
  ExpectRoundTrips(kRejectReasonNames);
  ExpectRoundTrips(kDetectionFailureNames);
  ExpectRoundTrips(kOrientationRuleNames);
  ExpectRoundTrips(kCornerFitStatusNames);
  ExpectRoundTrips(kLmTerminationNames);
}

TEST(EnumNames, NameFunctionsAndParsersComeFromTheTables) {
  for (const auto& [value, name] : kCalibrationMethodNames) {
    EXPECT_STREQ(CalibrationMethodName(value), name);
    CalibrationMethod parsed = CalibrationMethod::kPaper;
    EXPECT_TRUE(ParseCalibrationMethod(name, &parsed));
    EXPECT_EQ(parsed, value);
  }
  for (const auto& [value, name] : kRejectReasonNames) EXPECT_STREQ(RejectReasonName(value), name);
  for (const auto& [value, name] : kQpsoTerminationNames) {
    EXPECT_STREQ(QpsoTerminationName(value), name);
  }
  CalibrationMethod untouched = CalibrationMethod::kLm;
  EXPECT_FALSE(ParseCalibrationMethod("newton", &untouched));
  EXPECT_EQ(untouched, CalibrationMethod::kLm);
  EXPECT_EQ(internal::NameList(kCalibrationMethodNames), "paper, qpso, lm, hybrid");
}

// As NLOHMANN_JSON_SERIALIZE_ENUM did: an unknown name or a non-string reads as the first
// value, an unknown value writes as the first name.
TEST(EnumNames, JsonFallsBackToTheFirstEntryAsNlohmannDid) {
  EXPECT_EQ(nlohmann::json("newton").get<CalibrationMethod>(), CalibrationMethod::kPaper);
  EXPECT_EQ(nlohmann::json(3).get<QpsoTermination>(), QpsoTermination::kNotRun);
  EXPECT_EQ(nlohmann::json(static_cast<RejectReason>(99)), "none");
}

}  // namespace
}  // namespace calibd
