// Reading a calibration result back: a round trip through to_json(CalibrationResult) keeps
// every field the readers need, and every malformed document is refused with the field named,
// whatever the JSON types, without a throw and without quoting raw bytes.
#include "core/calibration_document.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <unistd.h>

#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <regex>
#include <sstream>

#include "core/calibration.h"
#include "core/capture_scheduler.h"
#include "tests/core/synthetic_views.h"

namespace calibd {
namespace {

using nlohmann::json;

// One small LM calibration on projected corners, shared by the tests.
const CalibrationResult& Result() {
  static const CalibrationResult result = [] {
    const BoardSpec board;
    const auto poses =
        testing::SyntheticPoses(testing::SeedCamera(), testing::MantaSize(), board, 8, 3);
    const CalibrationData data =
        testing::SyntheticData(testing::SeedCamera(), testing::MantaSize(), board, poses, 0.05, 4);
    CalibrationOptions options;
    options.method = CalibrationMethod::kLm;
    options.validate = false;
    return Calibrate(data, options);
  }();
  return result;
}

json Document() { return json(Result()); }

std::string ErrorOf(const json& j) {
  CalibrationDocument doc;
  std::string error;
  EXPECT_FALSE(CalibrationDocumentFromJson(j, &doc, &error));
  return error;
}

TEST(CalibrationDocumentTest, RoundTripKeepsEveryField) {
  const CalibrationResult& r = Result();
  ASSERT_TRUE(r.usable) << r.error;
  ASSERT_TRUE(r.uncertainty.ok) << r.uncertainty.error;
  json j = Document();
  j["id"] = "cal-0007";
  CalibrationDocument doc;
  std::string error;
  // Through text, as from a file.
  ASSERT_TRUE(ParseCalibrationDocument(j.dump(2), &doc, &error)) << error;
  EXPECT_EQ(doc.id, "cal-0007");
  EXPECT_EQ(doc.verdict, j.value("verdict", ""));
  EXPECT_EQ(doc.method, "lm");
  EXPECT_EQ(doc.image_size, r.image_size);
  EXPECT_EQ(doc.board.cols, r.board.cols);
  EXPECT_EQ(doc.board.rows, r.board.rows);
  EXPECT_EQ(doc.board.square_mm, r.board.square_mm);
  EXPECT_EQ(doc.intrinsics.ToArray(), r.intrinsics.ToArray());
  EXPECT_EQ(doc.free_parameters, r.free_parameters);
  EXPECT_EQ(doc.FreeMask().FreeNames(), r.free_parameters);
  EXPECT_EQ(doc.rms_px, r.rms_px);
  EXPECT_EQ(doc.num_corners, r.num_points);
  EXPECT_EQ(doc.sse_px2, r.sse_px2);
  ASSERT_EQ(doc.views.size(), r.views.size());
  for (size_t i = 0; i < r.views.size(); ++i) {
    EXPECT_EQ(doc.views[i].name, r.views[i].name);
    EXPECT_TRUE(doc.views[i].used);
    EXPECT_EQ(doc.views[i].num_points, r.views[i].num_points);
    EXPECT_EQ(doc.views[i].rms_px, r.views[i].rms_px);
    EXPECT_EQ(doc.views[i].pose.rvec, r.views[i].pose.rvec);
    EXPECT_EQ(doc.views[i].pose.tvec_mm, r.views[i].pose.tvec_mm);
  }
  const auto& u = doc.uncertainty;
  ASSERT_TRUE(u.ok);
  EXPECT_EQ(u.names, r.uncertainty.names);
  EXPECT_EQ(u.std, r.uncertainty.std);
  ASSERT_TRUE(doc.HasCovariance());
  EXPECT_EQ(u.covariance, r.uncertainty.covariance);
  EXPECT_EQ(doc.CovarianceOrDiagonal(), r.uncertainty.covariance);
  EXPECT_EQ(u.residual_sigma_px, r.uncertainty.residual_sigma_px);
  EXPECT_EQ(u.degrees_of_freedom, r.uncertainty.degrees_of_freedom);
  EXPECT_EQ(u.grid_cols, r.uncertainty.grid_cols);
  EXPECT_EQ(u.grid_rows, r.uncertainty.grid_rows);
  EXPECT_EQ(u.projection_std_px, r.uncertainty.projection_std_px);
  EXPECT_EQ(u.projection_std_max_px, r.uncertainty.projection_std_max_px);
  // Nothing is lost: the document writes the JSON it was read from (compared as text reads
  // back, where a non-finite number is null).
  const auto text = [](const json& v) { return json::parse(v.dump()); };
  EXPECT_EQ(text(json(doc)), text(j));
  // Built from the result without JSON, it is the same document.
  json direct = DocumentFromResult(r);
  direct["id"] = "cal-0007";
  EXPECT_EQ(text(direct), text(j));
}

TEST(CalibrationDocumentTest, UnusedViewsAndOptionalFields) {
  json j = Document();
  j["views"].push_back({{"image", "bad.png"}, {"used", false}, {"reason", "unreadable image"}});
  j["verdict"] = "ok";
  j["image_size"] = {{"width", 1624}, {"height", 1234}};  // the object form is read too
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  EXPECT_EQ(doc.verdict, "ok");
  EXPECT_EQ(doc.image_size, (ImageSize{1624, 1234}));
  EXPECT_FALSE(doc.views.back().used);
  EXPECT_EQ(doc.views.back().reason, "unreadable image");

  // Optional parts absent: still a calibration, without uncertainty.
  for (const char* key : {"views", "uncertainty", "method", "num_corners", "sse_px2", "usable"}) {
    j.erase(key);
  }
  j["intrinsics"].erase("k3");
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  EXPECT_FALSE(doc.uncertainty.ok);
  EXPECT_EQ(doc.CovarianceOrDiagonal().size(), 0);
  EXPECT_EQ(doc.intrinsics.k3, 0.0);
  EXPECT_TRUE(doc.views.empty());
}

TEST(CalibrationDocumentTest, WithoutCovarianceFallsBackToTheDiagonal) {
  json j = Document();
  j["uncertainty"].erase("covariance");
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  ASSERT_TRUE(doc.uncertainty.ok);
  EXPECT_FALSE(doc.HasCovariance());
  const Eigen::MatrixXd c = doc.CovarianceOrDiagonal();
  const int n = static_cast<int>(Result().uncertainty.std.size());
  ASSERT_EQ(c.rows(), n);
  for (int i = 0; i < n; ++i) {
    EXPECT_DOUBLE_EQ(c(i, i), Result().uncertainty.std[i] * Result().uncertainty.std[i]);
    for (int k = 0; k < n; ++k) {
      if (k != i) {
        EXPECT_EQ(c(i, k), 0.0);
      }
    }
  }
}

TEST(CalibrationDocumentTest, UncertaintyNotOkIsAbsentNotAnError) {
  json j = Document();
  j["uncertainty"] = {{"ok", false}, {"error", "no degrees of freedom left"}};
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  EXPECT_FALSE(doc.uncertainty.ok);
  EXPECT_EQ(doc.uncertainty.error, "no degrees of freedom left");
}

TEST(CalibrationDocumentTest, EveryMalformedFieldIsNamed) {
  const json good = Document();
  auto with = [&](const std::function<void(json&)>& edit) {
    json j = good;
    edit(j);
    return ErrorOf(j);
  };
  EXPECT_EQ(ErrorOf(json::array()), "document: expected a JSON object");
  EXPECT_EQ(with([](json& j) { j.erase("schema"); }), "schema: missing");
  EXPECT_EQ(with([](json& j) { j["schema"] = "calibd.ground_truth/1"; }),
            "schema: must be \"calibd.calibration/1\", got \"calibd.ground_truth/1\" (not a "
            "calibd calibration result)");
  EXPECT_EQ(with([](json& j) {
              j["usable"] = false;
              j["error"] = "zhang failed";
            }),
            "usable: false: the calibration failed (zhang failed)");
  EXPECT_EQ(with([](json& j) { j["intrinsics"].erase("fx"); }), "intrinsics.fx: missing");
  EXPECT_EQ(with([](json& j) { j["intrinsics"]["cy"] = "638"; }),
            "intrinsics.cy: expected a number, got \"638\"");
  EXPECT_EQ(with([](json& j) { j["intrinsics"]["fy"] = -3.0; }),
            "intrinsics.fy: -3.000000: must be > 0");
  EXPECT_EQ(with([](json& j) { j["intrinsics"] = 5; }), "intrinsics: expected an object, got 5");
  EXPECT_EQ(with([](json& j) { j.erase("image_size"); }), "image_size: missing");
  EXPECT_EQ(with([](json& j) { j["image_size"] = "1624x1234"; }),
            "image_size: expected [width, height] or {\"width\", \"height\"}, got \"1624x1234\"");
  EXPECT_EQ(with([](json& j) {
              j["image_size"] = {1624, 0};
            }),
            "image_size: 1624x0: must be positive");
  EXPECT_EQ(with([](json& j) {
              j["image_size"] = {1624, 1.5};
            }),
            "image_size[1]: expected an integer, got 1.5");
  EXPECT_EQ(with([](json& j) {
              j["image_size"] = {{"width", 1624}};
            }),
            "image_size.height: missing");
  EXPECT_EQ(with([](json& j) {
              j["image_size"] = {1624, 12345678901234LL};
            }),
            "image_size[1]: 12345678901234: out of range");
  EXPECT_EQ(with([](json& j) { j["board"].erase("rows"); }), "board.rows: missing");
  EXPECT_EQ(with([](json& j) { j["board"]["cols"] = 2; }), "board: board.cols = 2: must be >= 3");
  EXPECT_EQ(with([](json& j) {
              j["free_parameters"] = {"fx", "f"};
            }),
            "free_parameters[1]: 'f' is not a parameter (fx fy skew cx cy k1 k2 p1 p2 k3 k4 k5 k6 "
            "s1 s2 s3 s4)");
  EXPECT_EQ(with([](json& j) {
              j["free_parameters"] = {"fy", "fx"};
            }),
            "free_parameters[1]: 'fx' out of packed order or repeated");
  EXPECT_EQ(with([](json& j) { j["free_parameters"] = json::array(); }),
            "free_parameters: empty: nothing was estimated");
  EXPECT_EQ(with([](json& j) { j.erase("rms_px"); }), "rms_px: missing");
  EXPECT_EQ(with([](json& j) { j["views"][2].erase("tvec_mm"); }), "views[2].tvec_mm: missing");
  EXPECT_EQ(with([](json& j) {
              j["views"][0]["rvec"] = {1, 2};
            }),
            "views[0].rvec: expected an array of 3 numbers");
  EXPECT_EQ(with([](json& j) { j["views"][1]["used"] = "yes"; }),
            "views[1].used: expected true or false");
  EXPECT_EQ(with([](json& j) { j["uncertainty"]["std"].erase("k1"); }),
            "uncertainty.std.k1: missing");
  EXPECT_EQ(with([](json& j) {
              j["uncertainty"]["estimated"] = {"fx", "fy"};
            }),
            "uncertainty.estimated: does not match free_parameters");
  const std::string n = std::to_string(Result().uncertainty.names.size());
  EXPECT_EQ(with([](json& j) { j["uncertainty"]["covariance"].erase(0); }),
            "uncertainty.covariance: expected " + n + " rows (one per estimated parameter)");
  EXPECT_EQ(with([](json& j) {
              j["uncertainty"]["covariance"][3] = {1, 2};
            }),
            "uncertainty.covariance[3]: expected " + n + " numbers");
  EXPECT_EQ(with([](json& j) { j["uncertainty"]["covariance"][0][1] = 1.0; }),
            "uncertainty.covariance: not symmetric");
  EXPECT_EQ(with([](json& j) { j["uncertainty"]["projection"]["grid_std_px"].erase(0); }),
            "uncertainty.projection.grid_std_px: expected grid_rows x grid_cols = 7 x 9 numbers");
}

TEST(CalibrationDocumentTest, TextAndFileErrors) {
  CalibrationDocument doc;
  std::string error;
  EXPECT_FALSE(ParseCalibrationDocument("{\"schema\": ", &doc, &error));
  EXPECT_EQ(error.rfind("not JSON: ", 0), 0u) << error;

  const auto dir = std::filesystem::temp_directory_path() /
                   ("calibd_document_test_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const std::string missing = (dir / "missing.json").string();
  EXPECT_FALSE(ReadCalibrationDocumentFile(missing, &doc, &error));
  EXPECT_EQ(error, "'" + missing + "': no such file");
  EXPECT_FALSE(ReadCalibrationDocumentFile(dir.string(), &doc, &error));
  EXPECT_EQ(error, "'" + dir.string() + "': not a regular file");

  const std::string file = (dir / "result.json").string();
  json j = Document();
  j["intrinsics"].erase("cx");
  std::ofstream(file) << j.dump();
  EXPECT_FALSE(ReadCalibrationDocumentFile(file, &doc, &error));
  EXPECT_EQ(error, "'" + file + "': intrinsics.cx: missing");

  std::ofstream(file, std::ios::trunc) << Document().dump();
  ASSERT_TRUE(ReadCalibrationDocumentFile(file, &doc, &error)) << error;
  EXPECT_EQ(doc.intrinsics.ToArray(), Result().intrinsics.ToArray());
  std::filesystem::remove_all(dir);
}

TEST(CalibrationDocumentTest, FieldsTheDaemonReadsAreTypeChecked) {
  const json good = Document();
  auto with = [&](const std::function<void(json&)>& edit) {
    json j = good;
    edit(j);
    return ErrorOf(j);
  };
  EXPECT_EQ(with([](json& j) { j["termination"] = 3; }), "termination: expected a string, got 3");
  EXPECT_EQ(with([](json& j) { j["finished_at"] = true; }),
            "finished_at: expected a string, got true");
  EXPECT_EQ(with([](json& j) { j["activated_at"] = json::array({1}); }),
            "activated_at: expected a string, got an array of 1");
  EXPECT_EQ(with([](json& j) {
              j["verdict_reasons"] = {{"figure", "views"}};
            }),
            "verdict_reasons: expected an array, got an object of 1 keys");
  EXPECT_EQ(with([](json& j) { j["validation"] = 5; }), "validation: expected an object, got 5");
  EXPECT_EQ(with([](json& j) {
              j["image_size"] = {1624, INT64_MIN};
            }),
            "image_size[1]: -9223372036854775808: out of range");
  EXPECT_EQ(with([](json& j) { j["board"]["cols"] = 1001; }),
            "board: 1001x" + std::to_string(Result().board.rows) +
                " inner corners: each side must be <= 1000");
  // The codec keeps what it read.
  json j = good;
  j["finished_at"] = "2026-12-13T18:15:00.000Z";
  j["activated_at"] = "2026-12-13T18:16:00.000Z";
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  EXPECT_EQ(doc.termination, good["termination"].get<std::string>());
  EXPECT_EQ(doc.finished_at, "2026-12-13T18:15:00.000Z");
  EXPECT_EQ(doc.activated_at, "2026-12-13T18:16:00.000Z");
}

// Every field, nested ones included, replaced by a value of every other JSON type: an error
// naming a field, never a throw, never a raw byte, never a long quote.
TEST(CalibrationDocumentTest, AnyValueOfTheWrongTypeIsAnErrorNeverAThrow) {
  const std::vector<json> values = {nullptr,
                                    true,
                                    -1,
                                    0,
                                    INT64_MIN,
                                    UINT64_MAX,
                                    1e300,
                                    -0.5,
                                    "x",
                                    std::string(10000, 'y') + "\xc3\xa9\x01",
                                    json::array(),
                                    json::array({1, 2, 3}),
                                    json::object(),
                                    {{"fx", "a"}}};
  // The leaves of the document, without repeats: two views, no corners or optimizer history.
  json good = Document();
  good["views"].erase(good["views"].begin() + 2, good["views"].end());
  for (json& view : good["views"]) view.erase("corners_px");
  good.erase("optimizer");
  const json leaves = good.flatten();
  int refused = 0;
  for (const auto& item : leaves.items()) {
    for (const json& v : values) {
      json j = good;
      j[json::json_pointer(item.key())] = v;
      CalibrationDocument doc;
      std::string error;
      bool ok = false;
      ASSERT_NO_THROW(ok = CalibrationDocumentFromJson(j, &doc, &error)) << item.key();
      if (ok) continue;  // e.g. an unknown field, or a value of the right type
      ++refused;
      EXPECT_FALSE(error.empty());
      EXPECT_LT(error.size(), 400u) << error;
      for (char c : error) EXPECT_TRUE(c >= 0x20 && c < 0x7f) << item.key() << ": " << error;
    }
  }
  EXPECT_GT(refused, 500);
}

TEST(CalibrationDocumentTest, MessagesQuoteUntrustedTextEscapedAndCut) {
  EXPECT_EQ(EscapeForMessage("plain text"), "plain text");
  EXPECT_EQ(EscapeForMessage(std::string("a\x01\n\xff\\b", 6)), "a\\x01\\x0a\\xff\\x5cb");
  EXPECT_EQ(EscapeForMessage(std::string(100, 'z')), std::string(64, 'z') + "... (100 bytes)");
  EXPECT_EQ(EscapeForMessage("abcdef", 3), "abc... (6 bytes)");
  EXPECT_EQ(JsonForMessage(json(5)), "5");
  EXPECT_EQ(JsonForMessage(json("caf\xc3\xa9")), "\"caf\\u00e9\"");
  EXPECT_EQ(JsonForMessage(json(std::string(70, 'q'))),
            "\"" + std::string(64, 'q') + "\"... (70 bytes)");
  EXPECT_EQ(JsonForMessage(json::array({1, 2})), "an array of 2");
  EXPECT_EQ(JsonForMessage(json::object()), "an object of 0 keys");
  // A UTF-8 sequence cut in two is replaced, not thrown.
  EXPECT_NO_THROW(JsonForMessage(json(std::string(63, 'q') + "\xc3\xa9")));
  // nlohmann quotes the input it stopped at (here a whole unterminated string): escaped, cut.
  for (const std::string& text :
       {"\"" + std::string(500, 'w'), "\"\xff\xfe" + std::string(500, 'w')}) {
    try {
      const json parsed = json::parse(text);
      ADD_FAILURE() << "parsed: " << parsed.dump();
    } catch (const json::parse_error& e) {
      const std::string m = JsonParseErrorForMessage(e.what());
      EXPECT_LT(m.size(), 400u) << m;
      EXPECT_THAT(m, ::testing::HasSubstr("last read: '"));
      for (char c : m) EXPECT_TRUE(c >= 0x20 && c < 0x7f) << m;
    }
  }
}

// ---------------------------------------------------------------------------------------
// The files on disk stay the same: results of every kind, written by the writer as it was
// before the document type (captured once, tests/core/data/calibration_*.json), are what the
// writer writes now, and load and re-serialize identically. The wall-clock figures (and the
// QPSO report's seconds) are zeroed on both sides: they are the only figures a rerun changes.
// CALIBD_WRITE_GOLDEN=1 rewrites the files instead of comparing (only ever with the writer
// that the files are meant to pin).

const std::filesystem::path kGoldenDir =
    std::filesystem::path(CALIBD_SOURCE_DIR) / "tests/core/data";

void ZeroWallClock(CalibrationResult* r) {
  r->zhang_wall_s = r->qpso_wall_s = r->lm_wall_s = r->total_wall_s = 0.0;
  r->validation_wall_s = r->outliers_wall_s = 0.0;
  r->qpso_report =
      std::regex_replace(r->qpso_report, std::regex(", [0-9.]+ s on "), ", 0.000 s on ");
}

// A 7x5 board keeps the files small.
BoardSpec GoldenBoard() {
  BoardSpec board;
  board.cols = 7;
  board.rows = 5;
  return board;
}

CalibrationData GoldenData(int num_views = 8) {
  const BoardSpec board = GoldenBoard();
  const auto poses =
      testing::SyntheticPoses(testing::SeedCamera(), testing::MantaSize(), board, num_views, 3);
  return testing::SyntheticData(testing::SeedCamera(), testing::MantaSize(), board, poses, 0.05, 4);
}

// One result of each kind the writer has branches for.
std::vector<std::pair<std::string, CalibrationResult>> GoldenResults() {
  std::vector<std::pair<std::string, CalibrationResult>> out;
  auto add = [&](const std::string& name, const CalibrationData& data, CalibrationOptions o) {
    CalibrationResult r = Calibrate(data, o);
    ZeroWallClock(&r);
    out.emplace_back(name, std::move(r));
  };
  const CalibrationData data = GoldenData();
  CalibrationOptions lm;
  lm.method = CalibrationMethod::kLm;
  // Uncertainty, validation with split half, outliers run, the gate passes (20 views).
  add("lm_validated", GoldenData(20), lm);
  CalibrationOptions bare = lm;
  bare.estimate_uncertainty = false;
  bare.validate = false;
  bare.outliers.enabled = false;
  bare.fixing.enabled = false;
  add("lm_bare", data, bare);  // no uncertainty, no validation, no outlier rejection
  CalibrationOptions qpso;
  qpso.method = CalibrationMethod::kQpso;
  qpso.qpso.num_particles = 8;
  qpso.qpso.max_iterations = 30;
  qpso.history_every = 10;
  qpso.validate = false;
  add("qpso", data, qpso);
  CalibrationOptions hybrid = qpso;
  hybrid.method = CalibrationMethod::kHybrid;
  hybrid.estimate_k3 = true;
  hybrid.estimate_skew = true;
  add("hybrid_fixed", data, hybrid);  // skew and k3 asked for: fixed parameters
  CalibrationOptions paper = qpso;
  paper.method = CalibrationMethod::kPaper;
  paper.paper_views = {0, 2};
  add("paper", data, paper);
  // Outliers: one corner 6 px off, one view of another camera.
  CalibrationData outliers = GoldenData(10);
  outliers.views[3].corners_px[17] += Eigen::Vector2d(6.0, -4.0);
  {
    CameraIntrinsics other = testing::SeedCamera();
    other.fx_px *= 1.08;
    other.k1 += 0.2;
    const BoardSpec board = GoldenBoard();
    const auto poses = testing::SyntheticPoses(other, testing::MantaSize(), board, 1, 11);
    outliers.views[6] =
        testing::SyntheticData(other, testing::MantaSize(), board, poses, 0.05, 12).views[0];
    outliers.views[6].name = "view6";
  }
  add("lm_outliers", outliers, lm);
  CalibrationOptions invalid = lm;
  invalid.qpso.num_particles = 0;
  invalid.history_every = 0;
  add("failed_invalid", data, invalid);
  add("failed_one_view", GoldenData(1), lm);
  return out;
}

std::string ReadText(const std::filesystem::path& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

// Documents as the programs around the writer extend it (their JSON as they wrote it before
// the document type): `calibd calibrate --images` lists the images without a board among the
// views, `calibd calibrate --replay` adds what the capture scheduler said of each view and of
// the recording, the daemon adds finished_at, and on save forced, id and activated_at.
std::vector<std::pair<std::string, json>> GoldenExtendedDocuments(
    const std::vector<std::pair<std::string, CalibrationResult>>& results) {
  const CalibrationResult& lm = results.front().second;
  std::vector<std::pair<std::string, json>> out;
  {
    json doc = lm;
    json views = json::array();
    for (size_t i = 0; i < doc["views"].size(); ++i) {
      if (i == 2)
        views.push_back({{"image", "blurred.png"}, {"used", false}, {"reason", "no board found"}});
      views.push_back(doc["views"][i]);
    }
    views.push_back({{"image", "zz_dark.png"}, {"used", false}, {"reason", "unreadable image"}});
    doc["views"] = views;
    out.emplace_back("calibrate_images", doc);
  }
  {
    json doc = results[5].second;  // with outliers: a rejected view gets its capture reason
    for (size_t i = 0; i < doc["views"].size(); ++i) {
      json& v = doc["views"][i];
      v["reason"] =
          i == 0 ? "first view" : "new cells " + std::to_string(i) + " (top-left), tilt left";
      v["frame"] = static_cast<uint64_t>(100 + 7 * i);
      v["timestamp_s"] = 3.25 + 0.5 * i;
      v["sharpness_per_px"] = 0.125 * (i + 1);
      v["num_frames_averaged"] = 1 + static_cast<int>(i % 3);
    }
    CaptureGuidance g;
    g.ready = true;
    g.frames_seen = 412;
    g.num_kept = static_cast<int>(doc["views"].size());
    g.min_views = 10;
    g.coverage = 0.875;
    g.border_coverage = 0.75;
    g.missing = {"cell r0c7 (top-right corner)", "tilt up"};
    g.next_pose.valid = true;
    g.next_pose.center_u_px = 1500.5;
    g.next_pose.center_v_px = 80.25;
    g.next_pose.size = 0.3;
    g.next_pose.tilt_x_deg = -40;
    g.next_pose.tilt_y_deg = 0;
    g.next_pose.text = "move the board to the top-right corner, tilt it up ~40 deg";
    g.rejected = {{"motion", 120}, {"no_board", 3}, {"redundant", 270}, {"blur", 0}};
    const json gj = g;
    doc["capture"] = {{"frames_seen", gj["frames_seen"]},
                      {"kept", gj["kept"]},
                      {"rejected", gj["rejected"]},
                      {"coverage", gj["coverage"]},
                      {"border_coverage", gj["border_coverage"]},
                      {"ready", gj["ready"]},
                      {"missing", gj["missing"]},
                      {"next_pose", gj["next_pose"]},
                      {"fps", 12.5}};
    out.emplace_back("calibrate_replay", doc);
  }
  {
    json doc = results[3].second;  // hybrid, fixed parameters; the gate fails (8 views)
    doc["finished_at"] = "2026-12-13T18:15:00.123Z";
    out.emplace_back("daemon_candidate", doc);
    doc["forced"] = true;
    doc["activated_at"] = "2026-12-13T18:16:00.000Z";
    doc["id"] = "20261213T181600.000Z";
    out.emplace_back("daemon_active", doc);
  }
  return out;
}

TEST(CalibrationDocumentGoldenTest, TheWriterWritesWhatItWroteBefore) {
  const bool write = std::getenv("CALIBD_WRITE_GOLDEN") != nullptr;
  for (const auto& [name, result] : GoldenResults()) {
    const std::filesystem::path file = kGoldenDir / ("calibration_" + name + ".json");
    // Through text on both sides: a non-finite number is written as null.
    const json now = json::parse(json(result).dump());
    if (write) {
      std::filesystem::create_directories(kGoldenDir);
      std::ofstream(file) << now.dump(2) << "\n";
      continue;
    }
    ASSERT_TRUE(std::filesystem::exists(file)) << file;
    const json before = json::parse(ReadText(file));
    EXPECT_EQ(now, before) << name << ": " << json::diff(before, now).dump(1);
  }
  if (write) {
    for (const auto& [name, doc] : GoldenExtendedDocuments(GoldenResults())) {
      std::ofstream(kGoldenDir / ("calibration_" + name + ".json")) << doc.dump(2) << "\n";
    }
  }
}

// Every document written before that holds a calibration loads, and writes back the same
// JSON; a failed one is refused naming why.
TEST(CalibrationDocumentGoldenTest, DocumentsWrittenBeforeLoadAndWriteBackTheSame) {
  int num_loaded = 0, num_refused = 0;
  for (const auto& entry : std::filesystem::directory_iterator(kGoldenDir)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind("calibration_", 0) != 0 || entry.path().extension() != ".json") continue;
    const json before = json::parse(ReadText(entry.path()));
    CalibrationDocument doc;
    std::string error;
    const bool ok = CalibrationDocumentFromJson(before, &doc, &error);
    if (before["usable"] == false) {
      EXPECT_FALSE(ok) << name;
      EXPECT_EQ(error.rfind("usable: false: the calibration failed (", 0), 0u)
          << name << ": " << error;
      ++num_refused;
      continue;
    }
    ASSERT_TRUE(ok) << name << ": " << error;
    const json after = json::parse(json(doc).dump());
    EXPECT_EQ(after, before) << name << ": " << json::diff(before, after).dump(1);
    ++num_loaded;
  }
  EXPECT_EQ(num_loaded, 10);
  EXPECT_EQ(num_refused, 2);
}

// What the readers need, typed: the daemon's fields, the capture scheduler's, a failed
// result's error (only the reader refuses a failed document; the writer writes it).
TEST(CalibrationDocumentGoldenTest, TheTypedFieldsHoldWhatTheFilesSay) {
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(ReadCalibrationDocumentFile((kGoldenDir / "calibration_daemon_active.json").string(),
                                          &doc, &error))
      << error;
  EXPECT_EQ(doc.id, "20261213T181600.000Z");
  EXPECT_EQ(doc.activated_at, "2026-12-13T18:16:00.000Z");
  EXPECT_EQ(doc.finished_at, "2026-12-13T18:15:00.123Z");
  EXPECT_TRUE(doc.forced);
  EXPECT_EQ(doc.method, "hybrid");
  EXPECT_EQ(doc.verdict, "fail");
  ASSERT_FALSE(doc.verdict_reasons.empty());
  ASSERT_TRUE(doc.verdict_reasons[0].check.has_value());
  EXPECT_EQ(doc.verdict_reasons[0].Message(), doc.verdict_reasons[0].check->message);
  EXPECT_FALSE(doc.fixed_parameters.empty());
  EXPECT_FALSE(doc.optimizer.history.empty());

  ASSERT_TRUE(ReadCalibrationDocumentFile(
      (kGoldenDir / "calibration_calibrate_replay.json").string(), &doc, &error))
      << error;
  ASSERT_TRUE(doc.capture.has_value());
  EXPECT_EQ(doc.capture->frames_seen, 412);
  EXPECT_EQ(doc.capture->rejected.at("redundant"), 270);
  EXPECT_EQ(doc.capture->fps, 12.5);
  ASSERT_TRUE(doc.views[1].capture.has_value());
  EXPECT_EQ(doc.views[1].capture->frame, 107u);
  EXPECT_EQ(doc.views[1].reason, "new cells 1 (top-left), tilt left");
  EXPECT_FALSE(doc.outliers.views.empty());

  ASSERT_TRUE(ReadCalibrationDocumentFile(
      (kGoldenDir / "calibration_calibrate_images.json").string(), &doc, &error))
      << error;
  EXPECT_FALSE(doc.views[2].fitted);
  EXPECT_EQ(doc.views[2].reason, "no board found");
  EXPECT_TRUE(doc.views[3].fitted);

  const auto results = GoldenResults();
  const CalibrationResult& failed = results[6].second;
  ASSERT_FALSE(failed.usable);
  const CalibrationDocument written = DocumentFromResult(failed);
  EXPECT_FALSE(written.usable);
  EXPECT_EQ(written.termination, "invalid_input");
  EXPECT_EQ(json(written)["error"], failed.error);
}

// The same calibration on a ChArUco board whose views each hold part of it (corner ids).
const CalibrationResult& CharucoResult() {
  static const CalibrationResult result = [] {
    const CharucoBoardSpec charuco;
    const BoardSpec board = charuco.ChessboardEquivalent();
    const auto poses =
        testing::SyntheticPoses(testing::SeedCamera(), testing::MantaSize(), board, 8, 3);
    const CalibrationData data = testing::AsPartialCharucoViews(
        testing::SyntheticData(testing::SeedCamera(), testing::MantaSize(), board, poses, 0.05, 4),
        charuco, 5);
    CalibrationOptions options;
    options.method = CalibrationMethod::kLm;
    options.validate = false;
    return Calibrate(data, options);
  }();
  return result;
}

TEST(CalibrationDocumentTest, CharucoBoardAndCornerIdsRoundTrip) {
  const CalibrationResult& r = CharucoResult();
  ASSERT_TRUE(r.usable) << r.error;
  ASSERT_TRUE(r.charuco.has_value());
  const json j = json(r);
  EXPECT_EQ(j["board"], json({{"type", "charuco"},
                              {"squares_x", 12},
                              {"squares_y", 9},
                              {"square_mm", 30.0},
                              {"marker_mm", 22.0},
                              {"dictionary", "DICT_5X5_1000"},
                              {"layout", "opencv_4.6"},
                              {"cols", 11},
                              {"rows", 8}}));
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(ParseCalibrationDocument(j.dump(), &doc, &error)) << error;
  ASSERT_TRUE(doc.charuco.has_value());
  EXPECT_EQ(doc.charuco->Describe(), r.charuco->Describe());
  EXPECT_EQ(doc.board.cols, 11);
  EXPECT_EQ(doc.board.rows, 8);
  ASSERT_EQ(doc.views.size(), r.views.size());
  for (size_t i = 0; i < r.views.size(); ++i) {
    // Every view is partial, and says which corners it holds.
    EXPECT_LT(r.views[i].corner_ids.size(), 88u) << i;
    EXPECT_EQ(r.views[i].corner_ids.size(), r.views[i].corners_px.size()) << i;
    EXPECT_EQ(doc.views[i].corner_ids, r.views[i].corner_ids) << i;
    EXPECT_EQ(doc.views[i].corners_px, r.views[i].corners_px) << i;
    EXPECT_EQ(j["views"][i]["corner_ids"], json(r.views[i].corner_ids)) << i;
  }
  EXPECT_EQ(json(doc), j);  // re-serializes to what it was read from
}

TEST(CalibrationDocumentTest, OldChessboardDocumentsHaveNoIdsAndStillLoad) {
  json j = Document();
  EXPECT_FALSE(j["board"].contains("type"));
  EXPECT_FALSE(j["views"][0].contains("corner_ids"));
  CalibrationDocument doc;
  std::string error;
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  EXPECT_FALSE(doc.charuco.has_value());
  EXPECT_TRUE(doc.views[0].corner_ids.empty());
  EXPECT_EQ(doc.views[0].corners_px.size(), 88u);
  j["board"]["type"] = "chessboard";  // the type may be spelled out
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  EXPECT_FALSE(doc.charuco.has_value());
  // A rejected corner of a chessboard document has no corner_id: it is read as its canonical
  // index.
  j["outliers"]["corners"] = json::array({{{"image", "view0"}, {"view", 0}, {"corner", 17}}});
  ASSERT_TRUE(CalibrationDocumentFromJson(j, &doc, &error)) << error;
  ASSERT_EQ(doc.outliers.corners.size(), 1u);
  EXPECT_EQ(doc.outliers.corners[0].corner_id, 17);
}

TEST(CalibrationDocumentTest, RefusesBadCornerIdsAndBoardsNamingTheField) {
  const json good = json(CharucoResult());
  const size_t n = good["views"][1]["corners_px"].size();
  using Edit = std::function<void(json&)>;
  const std::vector<std::pair<Edit, std::string>> cases = {
      {[](json& j) { j["views"][1]["corner_ids"].erase(0); },
       "views[1].corner_ids: " + std::to_string(n - 1) + " ids for " + std::to_string(n) +
           " corners_px: must be one per corner"},
      {[](json& j) { j["views"][1]["corner_ids"][2] = 88; },
       "views[1].corner_ids[2]: 88: must be in [0, 88) (the board's corners)"},
      {[](json& j) { j["views"][1]["corner_ids"][2] = -1; },
       "views[1].corner_ids[2]: -1: must be in [0, 88)"},
      {[](json& j) { j["views"][1]["corner_ids"][3] = j["views"][1]["corner_ids"][0]; },
       "views[1].corner_ids[3]: "},
      {[](json& j) { j["views"][1]["corner_ids"][0] = "7"; },
       "views[1].corner_ids[0]: expected an integer, got \"7\""},
      {[](json& j) { j["views"][1]["corner_ids"][0] = 2.5; },
       "views[1].corner_ids[0]: expected an integer, got 2.5"},
      {[](json& j) { j["views"][1]["corner_ids"] = "all"; },
       "views[1].corner_ids: expected an array"},
      {[](json& j) { j["views"][0].erase("corner_ids"); },
       "views[0].corner_ids: missing: a ChArUco view's corners_px need their ids"},
      {[](json& j) { j["views"][0].erase("corners_px"); },
       "views[0].corner_ids: given without corners_px"},
      {[](json& j) { j["board"]["type"] = "aprilgrid"; },
       "board.type: 'aprilgrid': must be \"chessboard\" or \"charuco\""},
      {[](json& j) { j["board"]["cols"] = 12; }, "board.cols: 12: must be squares_x - 1 = 11"},
      {[](json& j) { j["board"]["marker_mm"] = 30; }, "board: board.marker_mm = 30"},
      {[](json& j) { j["board"]["dictionary"] = "DICT_9X9\x01"; },
       "board.dictionary: 'DICT_9X9\\x01': not one of OpenCV 4.6's dictionaries"},
      {[](json& j) { j["board"]["squares_x"] = 2; },
       "board: board.squares_x = 2: must be in [3, 100]"},
      {[](json& j) { j["board"].erase("squares_y"); }, "board.squares_y: missing"},
  };
  for (const auto& [edit, expected] : cases) {
    json j = good;
    edit(j);
    const std::string error = ErrorOf(j);
    EXPECT_NE(error.find(expected), std::string::npos)
        << "expected '" << expected << "', got '" << error << "'";
  }
  // The duplicate is named as one.
  json j = good;
  j["views"][1]["corner_ids"][3] = j["views"][1]["corner_ids"][0];
  EXPECT_NE(ErrorOf(j).find("a duplicate"), std::string::npos) << ErrorOf(j);
}

}  // namespace
}  // namespace calibd
