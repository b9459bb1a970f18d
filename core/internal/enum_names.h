// One name table per enum, from which its name function, its parser and its JSON codec all
// come, so that a name is written once:
//
//   enum class Verdict { kOk, kDegraded, kDrifted };
//   inline constexpr internal::EnumName<Verdict> kVerdictNames[] = {
//       {Verdict::kOk, "ok"}, {Verdict::kDegraded, "degraded"}, {Verdict::kDrifted, "drifted"}};
//   CALIBD_ENUM_JSON(Verdict, kVerdictNames)
//
//   internal::NameOf(kVerdictNames, v)          // "ok"; `unknown` for a value not listed
//   internal::ParseName(kVerdictNames, "ok")    // std::optional<Verdict>
//   internal::NameList(kVerdictNames)           // "ok, degraded, drifted"
//
// The JSON codec behaves as NLOHMANN_JSON_SERIALIZE_ENUM, which it replaces: a value not in
// the table is written as the table's first name, and a JSON value that is not one of the
// names reads as the table's first value. Callers that must refuse unknown names (the
// configuration, the protocol) check with ParseName() first.
#pragma once

#include <cstddef>
#include <optional>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

namespace calibd::internal {

template <typename Enum>
struct EnumName {
  Enum value;
  const char* name;
};

template <typename Enum, std::size_t N>
constexpr const char* NameOf(const EnumName<Enum> (&table)[N], Enum value,
                             const char* unknown = "?") {
  for (const EnumName<Enum>& entry : table) {
    if (entry.value == value) return entry.name;
  }
  return unknown;
}

template <typename Enum, std::size_t N>
constexpr std::optional<Enum> ParseName(const EnumName<Enum> (&table)[N], std::string_view name) {
  for (const EnumName<Enum>& entry : table) {
    if (name == entry.name) return entry.value;
  }
  return std::nullopt;
}

// The names in table order, joined by ", ".
template <typename Enum, std::size_t N>
std::string NameList(const EnumName<Enum> (&table)[N]) {
  std::string out;
  for (const EnumName<Enum>& entry : table) {
    if (!out.empty()) out += ", ";
    out += entry.name;
  }
  return out;
}

}  // namespace calibd::internal

// to_json / from_json for `Enum` from its name table, and EnumNamesOf(Enum{}) returning the
// table (in the enum's namespace, found by ADL), for readers that list the allowed names.
#define CALIBD_ENUM_JSON(Enum, table)                                                          \
  inline constexpr decltype(auto) EnumNamesOf(Enum) { return (table); }                        \
  inline void to_json(nlohmann::json& j, const Enum& e) {                                      \
    j = ::calibd::internal::NameOf(table, e, table[0].name);                                   \
  }                                                                                            \
  inline void from_json(const nlohmann::json& j, Enum& e) {                                    \
    const auto* name = j.is_string() ? j.get_ptr<const nlohmann::json::string_t*>() : nullptr; \
    const auto parsed =                                                                        \
        name != nullptr ? ::calibd::internal::ParseName(table, *name) : std::nullopt;          \
    e = parsed ? *parsed : table[0].value;                                                     \
  }
