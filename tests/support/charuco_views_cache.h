// Rendered ChArUco views made once per build (test_data_cache.h) and read back: the sets the
// ChArUco and lens-model tests calibrate from.
#pragma once

#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "core/camera_model.h"
#include "core/charuco_board.h"
#include "tests/support/test_data_cache.h"
#include "tools/render/board_renderer.h"

namespace calibd::testing {

// "view07.png": the name of view k in the cache, and of its CalibrationView.
inline std::string CachedViewName(size_t k) {
  char name[32];
  std::snprintf(name, sizeof(name), "view%02zu.png", k);
  return name;
}

// `poses` of `board` through `camera`, rendered with base seed `seed` (RenderOptions'
// defaults otherwise: blur 0.8 px, noise 2 grey levels) under `key`, read back as grey images
// in pose order (an image that cannot be read fails the test and is empty).
inline std::vector<cv::Mat> CachedCharucoViews(const std::string& key,
                                               const CameraIntrinsics& camera, ImageSize size,
                                               const CharucoBoardSpec& board,
                                               const std::vector<Pose>& poses, uint64_t seed) {
  const std::filesystem::path dir = CachedTestData(key, [&](const std::filesystem::path& out) {
    for (size_t k = 0; k < poses.size(); ++k) {
      RenderOptions render;
      render.seed = ViewRenderSeed(seed, static_cast<int>(k));
      const cv::Mat image = RenderCharucoView(camera, size, board, poses[k], render);
      ASSERT_TRUE(cv::imwrite((out / CachedViewName(k)).string(), image));
    }
  });
  EXPECT_FALSE(dir.empty());
  std::vector<cv::Mat> images;
  for (size_t k = 0; k < poses.size(); ++k) {
    images.push_back(cv::imread((dir / CachedViewName(k)).string(), cv::IMREAD_GRAYSCALE));
    EXPECT_FALSE(images.back().empty()) << CachedViewName(k);
  }
  return images;
}

}  // namespace calibd::testing
