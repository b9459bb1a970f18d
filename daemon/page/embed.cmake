# Writes OUTPUT, a C++ source defining calibd::OperatorPageHtml() as the text of INPUT (the
# operator's page, daemon/page/index.html), at build time.
file(READ "${INPUT}" content)
string(FIND "${content}" ")calibd_page\"" clash)
if(NOT clash EQUAL -1)
  message(FATAL_ERROR "${INPUT} holds the raw string's delimiter )calibd_page\"")
endif()
file(WRITE "${OUTPUT}" "// Generated from daemon/page/index.html by daemon/page/embed.cmake: do not edit.
#include \"daemon/operator_page.h\"

namespace calibd {

const char* OperatorPageHtml() {
  return R\"calibd_page(${content})calibd_page\";
}

}  // namespace calibd
")
