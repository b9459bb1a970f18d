// Every kind of result calibd writes can be read by `calibd report`, `calibd export` and
// `calibd verify`: a failing calibration is exactly the one an operator needs the report for
// (issue 12, item 6: a result with "verdict": "fail" was refused by report because the
// quality gate's reasons are objects, not strings).
//
// The kinds, made from the bundled recordings (few iterations and particles: the documents'
// shape is what matters, not their accuracy):
//   - `calibd calibrate --images` with every method, on 9 views (the gate wants 10: verdict
//     fail, exit 12) and on all 15 (lm: verdict pass, exit 0);
//   - `calibd calibrate --replay` on the hand-held recording (4 views kept: fail);
//   - the daemon's candidate.json and active/calibration.json after `calibd run --once`, and
//     the candidate of a `--once` whose gate cannot pass (exit 12, nothing activated).
// Each test case makes its kind and sends each of its documents through report (exit 0, the page
// shows the verdict and every reason), export in each format (exit 0; mrcal refuses a skewed camera
// by design) and verify against the views it was made from (exit 0, 10 or 11: a verdict, and the
// document written). And the document codec (core/calibration_document.h) reads each one and
// writes back the same JSON: nothing a program writes is lost when a document is loaded.
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "core/calibration_document.h"
#include "core/quality_gate.h"
#include "tests/commands/calibd_process.h"
#include "tests/daemon/daemon_harness.h"

namespace calibd {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using ::testing::AnyOf;
using testing::CommandRun;
using ::testing::Eq;
using ::testing::HasSubstr;
using testing::RunCalibd;
using namespace std::chrono_literals;

const fs::path kData = fs::path(CALIBD_SOURCE_DIR) / "replay_data";

std::string Read(const fs::path& path) {
  std::stringstream s;
  s << std::ifstream(path).rdbuf();
  return s.str();
}

std::string HtmlEscaped(const std::string& text) {
  std::string out;
  for (char c : text) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

// What wrote the documents of one kind: its exit status and output, the documents, and the
// views they were made from (verify's fresh views).
struct Made {
  int status = -1;
  std::string output;
  std::vector<fs::path> documents;
  fs::path images;
};

// Each test case makes its own kind (CTest runs every case in a process of its own, so a
// suite-wide set-up would make every kind once per case).
class ResultRoundTripTest : public ::testing::TestWithParam<std::string> {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("calibd_round_trip_" + std::to_string(::getpid()) + "_" + GetParam());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  Made Make(const std::string& kind) {
    const fs::path manta = kData / "manta_seed15";
    const std::string board = " --board 11x8 --square-mm 30 --quiet";
    const std::string fast = " --particles 8 --iterations 15";
    auto calibrate = [&](const std::string& images_option, const fs::path& images,
                         const std::string& method) {
      Made m;
      m.images = images;
      m.documents = {dir_ / "result.json"};
      const CommandRun r =
          RunCalibd("calibrate " + images_option + " " + images.string() + " --method " + method +
                    (method == "lm" ? "" : fast) + board + " --out " + m.documents[0].string());
      m.status = r.status;
      m.output = r.output;
      return m;
    };
    if (kind == "calibrate_lm_pass") return calibrate("--images", manta, "lm");
    if (kind.rfind("calibrate_", 0) == 0 && kind != "calibrate_replay_fail") {
      // 9 views: the gate wants 10, as in the issue.
      const fs::path nine = dir_ / "nine_views";
      fs::create_directories(nine);
      for (int i = 0; i < 9; ++i) {
        const std::string name = "view0" + std::to_string(i) + ".png";
        fs::copy_file(manta / name, nine / name);
      }
      const std::string method = kind.substr(10, kind.size() - 10 - 5);  // calibrate_X_fail
      return calibrate("--images", nine, method);
    }
    if (kind == "calibrate_replay_fail") {
      return calibrate("--replay", kData / "handheld_seed3", "lm");
    }
    // The daemon on the bundled stream, `run --once`: a passing result is both the candidate
    // and the active calibration; a gate that cannot pass leaves the candidate only.
    json config = testing::ReplayConfig(dir_.string());
    // One pass: capture is complete when the recording ends (DaemonE2E's --once test loops,
    // and completes after a pass that kept nothing new).
    config["camera"]["loop"] = false;
    config["calibration"] = {{"method", "lm"}};
    if (kind == "daemon_fail") config["calibration"]["gate"] = {{"min_views", 1000}};
    const std::string path = testing::WriteConfig(dir_.string(), config);
    testing::DaemonProcess run(path, (dir_ / "daemon.log").string(),
                               {"--once", "--timeout", "300"});
    Made m;
    m.status = testing::ExitCode(run.Wait(330s));
    m.output = run.Log();
    m.images = manta;
    m.documents = {dir_ / "state" / "candidate.json"};
    if (kind == "daemon_pass")
      m.documents.push_back(dir_ / "state" / "active" / "calibration.json");
    return m;
  }

  // The codec: loads it, and writes back the JSON it read.
  void Codec(const fs::path& document) {
    const json before = json::parse(Read(document));
    CalibrationDocument doc;
    std::string error;
    ASSERT_TRUE(CalibrationDocumentFromJson(before, &doc, &error)) << error;
    const json after = json::parse(json(doc).dump());
    EXPECT_EQ(after, before) << json::diff(before, after).dump(1);
  }

  // report: exit 0, the page shows the verdict and every reason.
  void Report(const fs::path& document, const std::string& tag) {
    const json doc = json::parse(Read(document));
    const std::string verdict = doc.at("verdict");
    const fs::path out = dir_ / (tag + "_report");
    const CommandRun r =
        RunCalibd("report --calibration " + document.string() + " --out " + out.string());
    ASSERT_EQ(r.status, 0) << r.output;
    const std::string html = Read(out / "report.html");
    EXPECT_THAT(html, HasSubstr(verdict));
    ASSERT_TRUE(doc.contains("verdict_reasons"));
    if (verdict == "fail") {
      EXPECT_FALSE(doc["verdict_reasons"].empty());
    }
    for (const auto& reason : doc["verdict_reasons"]) {
      EXPECT_THAT(html, HasSubstr(HtmlEscaped(VerdictReasonText(reason)))) << reason.dump();
    }
  }

  // export: every format written (mrcal refuses a skewed camera, by design: core/export.h).
  void Export(const fs::path& document, const std::string& tag) {
    const double skew = json::parse(Read(document))["intrinsics"].value("skew", 0.0);
    for (const std::string format : {"opencv", "ros", "mrcal"}) {
      const fs::path out = dir_ / (tag + "_export." + format);
      const CommandRun r = RunCalibd("export --calibration " + document.string() + " --format " +
                                     format + " --out " + out.string());
      if (format == "mrcal" && skew != 0.0) {
        EXPECT_EQ(r.status, 1) << r.output;
        EXPECT_THAT(r.output, HasSubstr("skew"));
        continue;
      }
      ASSERT_EQ(r.status, 0) << format << ": " << r.output;
      EXPECT_GT(fs::file_size(out), 0u) << format;
    }
  }

  // verify against the views it was made from: a verdict (0, 10 or 11), the document written.
  void Verify(const fs::path& document, const fs::path& images, const std::string& tag) {
    const fs::path out = dir_ / (tag + "_verification.json");
    const CommandRun r =
        RunCalibd("verify --quiet --images " + images.string() + " --calibration " +
                  document.string() + " --out " + out.string());
    EXPECT_THAT(r.status, AnyOf(Eq(0), Eq(10), Eq(11))) << r.output;
    ASSERT_TRUE(fs::exists(out)) << r.output;
    const json verification = json::parse(Read(out));
    EXPECT_EQ(verification["schema"], "calibd.verification/1");
    EXPECT_EQ(verification["usable"], true) << verification.dump(2);
  }

  fs::path dir_;
};

TEST_P(ResultRoundTripTest, ReportExportAndVerifyReadIt) {
  const std::string kind = GetParam();
  const Made made = Make(kind);
  const bool passes = kind.find("pass") != std::string::npos;
  // 0: written and passing (--once: activated); 12: written, the quality gate failed.
  EXPECT_EQ(made.status, passes ? 0 : 12) << made.output;
  for (size_t i = 0; i < made.documents.size(); ++i) {
    const fs::path& document = made.documents[i];
    SCOPED_TRACE(document.string());
    ASSERT_TRUE(fs::exists(document)) << made.output;
    EXPECT_EQ(json::parse(Read(document)).value("verdict", ""), passes ? "pass" : "fail");
    const std::string tag = "document" + std::to_string(i);
    Codec(document);
    Report(document, tag);
    Export(document, tag);
    Verify(document, made.images, tag);
  }
}

INSTANTIATE_TEST_SUITE_P(EveryKind, ResultRoundTripTest,
                         ::testing::Values("calibrate_lm_pass", "calibrate_lm_fail",
                                           "calibrate_qpso_fail", "calibrate_hybrid_fail",
                                           "calibrate_paper_fail", "calibrate_replay_fail",
                                           "daemon_pass", "daemon_fail"),
                         [](const ::testing::TestParamInfo<std::string>& info) {
                           return info.param;
                         });

}  // namespace
}  // namespace calibd
