// Control protocol costs per message, without sockets: what the server spends on a request
// line before it dispatches it, and on writing a reply. (The status round trip over the socket
// while capturing and calibrating is the daemon benchmark's job.)
#include <string>

#include <benchmark/benchmark.h>

#include "protocol/control_protocol.h"

namespace calibd {
namespace {

void BM_ParseStatusRequest(benchmark::State& state) {
  const std::string line = R"({"id":12345,"cmd":"status"})";
  for (auto _ : state) {
    ParsedControlRequest p = ParseControlRequest(line);
    benchmark::DoNotOptimize(p);
  }
}
BENCHMARK(BM_ParseStatusRequest);

void BM_ParseInvalidJson(benchmark::State& state) {
  const std::string line = R"({"id":12345,"cmd":)";
  for (auto _ : state) {
    ParsedControlRequest p = ParseControlRequest(line);
    benchmark::DoNotOptimize(p);
  }
}
BENCHMARK(BM_ParseInvalidJson);

void BM_StatusReplyLine(benchmark::State& state) {
  // About the size of the status JSON the issue lists.
  const nlohmann::json data = {
      {"state", "capturing"},
      {"camera", {{"connected", true}, {"frames", 123456}, {"incomplete", 3}, {"fps", 29.97}}},
      {"capture",
       {{"kept", 17},
        {"target", 25},
        {"coverage", 0.71},
        {"ready", false},
        {"missing", {"top-left corner", "tilt about x"}},
        {"rejected", {{"blurred", 40}, {"moving", 311}, {"duplicate", 95}}}}},
      {"optimizer", {{"iteration", 0}, {"iterations", 600}, {"best_fitness", nullptr}}}};
  for (auto _ : state) {
    std::string line = ToControlLine(OkReply(12345, data));
    benchmark::DoNotOptimize(line);
  }
}
BENCHMARK(BM_StatusReplyLine);

void BM_LineReader64KiBOfRequests(benchmark::State& state) {
  std::string stream;
  while (stream.size() < 64 * 1024) stream += "{\"id\":1,\"cmd\":\"status\"}\n";
  LineReader::Item item;
  for (auto _ : state) {
    LineReader reader;
    for (size_t at = 0; at < stream.size(); at += 4096) {
      reader.Append(std::string_view(stream).substr(at, 4096));
      while (reader.Next(&item)) benchmark::DoNotOptimize(item);
    }
  }
  state.SetBytesProcessed(static_cast<int64_t>(state.iterations() * stream.size()));
}
BENCHMARK(BM_LineReader64KiBOfRequests);

}  // namespace
}  // namespace calibd

BENCHMARK_MAIN();
