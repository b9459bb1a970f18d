// The operator's page (daemon/page/index.html, compiled in): one self-contained HTML file,
// served by the HTTP server at GET / with "{{NONCE}}" replaced by the response's
// Content-Security-Policy nonce (daemon/http_server.h).
#pragma once

namespace calibd {

const char* OperatorPageHtml();

}  // namespace calibd
