// The names of a ChArUco board read from a file (a calibration document, a capture session),
// checked before CharucoBoardSpec::Validate() quotes them: a file's text is untrusted, so the
// message quotes it escaped and cut (EscapeForMessage). One check for both readers.
#pragma once

#include <string>

#include "core/calibration_document.h"
#include "core/charuco_board.h"

namespace calibd::internal {

// False, with the field ("dictionary" or "layout") and the message, when a name is not one
// OpenCV 4.6 reads.
inline bool CharucoNamesAreKnown(const CharucoBoardSpec& board, std::string* field,
                                 std::string* message) {
  if (FindArucoDictionary(board.dictionary) == nullptr) {
    *field = "dictionary";
    *message = "'" + EscapeForMessage(board.dictionary) + "': not one of OpenCV 4.6's dictionaries";
    return false;
  }
  if (board.layout != "opencv_4.6" && board.layout != "legacy") {
    *field = "layout";
    *message = "'" + EscapeForMessage(board.layout) + "': must be \"opencv_4.6\" or \"legacy\"";
    return false;
  }
  return true;
}

}  // namespace calibd::internal
