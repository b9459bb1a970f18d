// A struct's fields described once: CALIBD_FIELDS(Type, a, b, c) defines
//  - VisitFields(object, visitor): visitor("a", object.a), visitor("b", object.b), ... in the
//    order given (const and non-const), for readers and writers that need every key, such as
//    the daemon's strict configuration reader (daemon/config.cpp);
//  - to_json / from_json with the same keys (NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE).
// A struct whose configuration form differs from its fields (other key names, a subset) writes
// its VisitFields by hand, beside the struct, with the same shape.
#pragma once

#include <nlohmann/json.hpp>

#define CALIBD_FIELDS_VISIT_ONE(field) visitor(#field, object.field);

#define CALIBD_FIELDS(Type, ...)                                                    \
  NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(Type, __VA_ARGS__)                             \
  template <typename Visitor>                                                       \
  void VisitFields(Type& object, Visitor&& visitor) {                               \
    NLOHMANN_JSON_EXPAND(NLOHMANN_JSON_PASTE(CALIBD_FIELDS_VISIT_ONE, __VA_ARGS__)) \
  }                                                                                 \
  template <typename Visitor>                                                       \
  void VisitFields(const Type& object, Visitor&& visitor) {                         \
    NLOHMANN_JSON_EXPAND(NLOHMANN_JSON_PASTE(CALIBD_FIELDS_VISIT_ONE, __VA_ARGS__)) \
  }
