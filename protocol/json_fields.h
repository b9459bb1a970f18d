// The lenient reading and the writing of one member, shared by the codecs of protocol/
// (status.h, replies.h). Internal to protocol/: calibctl and the daemon use the codecs.
//
// Reading (Read*): `object` may be anything a peer sent. A member that is missing, null or of
// another type than the member's leaves `out` unset (std::nullopt); nothing here throws or
// aborts. The type rules:
//   std::string   a JSON string
//   bool          a JSON boolean
//   double        any JSON number (an integer is read as its value)
//   integers      a JSON integer (signed or unsigned) that fits the member's type; a float,
//                 even a whole one, is of another type
//   structs       a JSON object, read by the struct's own from_json (itself lenient)
//   lists         a JSON array; an element of another type is left out (ReadList)
//   maps          a JSON object; an entry of another type is left out
// Writing (Write*): a set member is written under its key, an unset one not at all
// (WriteNullable: as null).
#pragma once

#include <cstdint>
#include <limits>
#include <map>
#include <optional>
#include <string>
#include <type_traits>
#include <vector>

#include <nlohmann/json.hpp>

namespace calibd::protocol::detail {

using nlohmann::json;

// The member `key` of `object`: nullptr when `object` is not an object, or the member is
// missing or null.
inline const json* Find(const json& object, const char* key) {
  if (!object.is_object()) return nullptr;
  const auto it = object.find(key);
  if (it == object.end() || it->is_null()) return nullptr;
  return &*it;
}

// One value (not a member) as the type rules above read it.
inline std::optional<std::string> AsString(const json& v) {
  if (!v.is_string()) return std::nullopt;
  return v.get<std::string>();
}
inline std::optional<bool> AsBool(const json& v) {
  if (!v.is_boolean()) return std::nullopt;
  return v.get<bool>();
}
inline std::optional<double> AsDouble(const json& v) {
  if (!v.is_number()) return std::nullopt;
  return v.get<double>();
}
template <typename T>
std::optional<T> AsInteger(const json& v) {
  static_assert(std::is_integral_v<T> && !std::is_same_v<T, bool>);
  if (v.is_number_unsigned()) {
    const uint64_t u = v.get<uint64_t>();
    if (u > static_cast<uint64_t>(std::numeric_limits<T>::max())) return std::nullopt;
    return static_cast<T>(u);
  }
  if (v.is_number_integer()) {
    const int64_t i = v.get<int64_t>();
    if constexpr (std::is_unsigned_v<T>) {
      if (i < 0 || static_cast<uint64_t>(i) > std::numeric_limits<T>::max()) return std::nullopt;
    } else {
      if (i < static_cast<int64_t>(std::numeric_limits<T>::min()) ||
          i > static_cast<int64_t>(std::numeric_limits<T>::max())) {
        return std::nullopt;
      }
    }
    return static_cast<T>(i);
  }
  return std::nullopt;
}

// A value of type T by the rules above; structs through their from_json (found by ADL).
template <typename T>
std::optional<T> As(const json& v) {
  if constexpr (std::is_same_v<T, std::string>) {
    return AsString(v);
  } else if constexpr (std::is_same_v<T, bool>) {
    return AsBool(v);
  } else if constexpr (std::is_same_v<T, double>) {
    return AsDouble(v);
  } else if constexpr (std::is_integral_v<T>) {
    return AsInteger<T>(v);
  } else {
    if (!v.is_object()) return std::nullopt;
    T t;
    from_json(v, t);
    return t;
  }
}

template <typename T>
void Read(const json& object, const char* key, std::optional<T>& out) {
  out.reset();
  if (const json* v = Find(object, key)) out = As<T>(*v);
}

// A list: the array's elements of type T, in order; the others are left out.
template <typename T>
void ReadList(const json& object, const char* key, std::optional<std::vector<T>>& out) {
  out.reset();
  const json* v = Find(object, key);
  if (v == nullptr || !v->is_array()) return;
  std::vector<T> list;
  for (const json& element : *v) {
    if (auto e = As<T>(element)) list.push_back(std::move(*e));
  }
  out = std::move(list);
}

// A map: the object's entries of type T; the others are left out.
template <typename T>
void ReadMap(const json& object, const char* key, std::optional<std::map<std::string, T>>& out) {
  out.reset();
  const json* v = Find(object, key);
  if (v == nullptr || !v->is_object()) return;
  std::map<std::string, T> map;
  for (const auto& [name, element] : v->items()) {
    if (auto e = As<T>(element)) map.emplace(name, std::move(*e));
  }
  out = std::move(map);
}

template <typename T>
void Write(json& object, const char* key, const std::optional<T>& value) {
  if (value) object[key] = *value;
}

template <typename T>
void WriteNullable(json& object, const char* key, const std::optional<T>& value) {
  if (value) {
    object[key] = *value;
  } else {
    object[key] = nullptr;
  }
}

}  // namespace calibd::protocol::detail
