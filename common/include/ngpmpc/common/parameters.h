#pragma once
// A table of tunable parameters of an options struct, declared once: name, command-line flag,
// unit, range, meaning and where it lives in the struct. The struct's member initialisers are
// the defaults; validation, command-line flags, report.json and sweep overrides are all derived
// from the table, so a range or a meaning cannot drift between them.

#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <span>
#include <stdexcept>
#include <string>
#include <variant>
#include <vector>

namespace ngpmpc {

/// A parameter with a few named values (an enum, or a bool shown as two words).
template <class Options>
struct ChoiceMember {
  int (*get)(const Options&);
  void (*set)(Options&, int);
  std::vector<const char*> labels;  ///< index = the value get() returns
};

template <class Options>
struct Parameter {
  const char* name;     ///< snake_case: the report.json key and the sweep override's name
  const char* flag;     ///< command-line flag, with its dashes
  const char* unit;     ///< "m", "1/m", "m^3", "" for counts, shares and switches
  double lo, hi;        ///< closed range of numeric parameters (ignored for bool and choice)
  const char* meaning;  ///< what it does: the command-line help
  std::variant<double Options::*, int Options::*, bool Options::*, ChoiceMember<Options>> member;
};

/// The value as text, as the command line would take it ("0.002", "3", "true", "density").
template <class Options>
std::string parameterText(const Parameter<Options>& p, const Options& o) {
  return std::visit(
      [&](const auto& m) -> std::string {
        using M = std::decay_t<decltype(m)>;
        if constexpr (std::is_same_v<M, ChoiceMember<Options>>) {
          return m.labels.at(size_t(m.get(o)));
        } else if constexpr (std::is_same_v<M, bool Options::*>) {
          return o.*m ? "true" : "false";
        } else if constexpr (std::is_same_v<M, int Options::*>) {
          return std::to_string(o.*m);
        } else {
          char text[32];
          std::snprintf(text, sizeof(text), "%.9g", o.*m);
          return text;
        }
      },
      p.member);
}

/// The range as text with its unit, e.g. "[0, 0.05] m".
template <class Options>
std::string parameterRange(const Parameter<Options>& p) {
  char text[96];
  std::snprintf(text, sizeof(text), "[%g, %g]%s%s", p.lo, p.hi, *p.unit ? " " : "", p.unit);
  return text;
}

/// Empty when every numeric parameter of `o` lies in its range, else one line per parameter
/// that does not: "NAME must be in [LO, HI] UNIT, got VALUE".
template <class Options>
std::string validateParameters(std::span<const Parameter<Options>> table, const Options& o) {
  std::string errors;
  for (const Parameter<Options>& p : table) {
    double v = 0;
    if (const auto* d = std::get_if<double Options::*>(&p.member))
      v = o.**d;
    else if (const auto* i = std::get_if<int Options::*>(&p.member))
      v = o.**i;
    else
      continue;
    if (v >= p.lo && v <= p.hi) continue;
    if (!errors.empty()) errors += '\n';
    errors.append(p.name).append(" must be in ").append(parameterRange(p));
    errors.append(", got ").append(parameterText(p, o));
  }
  return errors;
}

/// Throws std::invalid_argument with validateParameters()'s lines.
template <class Options>
void requireParameters(std::span<const Parameter<Options>> table, const Options& o) {
  if (const std::string e = validateParameters(table, o); !e.empty())
    throw std::invalid_argument(e);
}

/// name -> value (numbers as numbers, switches as booleans, choices by label).
template <class Options>
nlohmann::json parametersToJson(std::span<const Parameter<Options>> table, const Options& o) {
  nlohmann::json j = nlohmann::json::object();
  for (const Parameter<Options>& p : table)
    std::visit(
        [&](const auto& m) {
          using M = std::decay_t<decltype(m)>;
          if constexpr (std::is_same_v<M, ChoiceMember<Options>>)
            j[p.name] = m.labels.at(size_t(m.get(o)));
          else
            j[p.name] = o.*m;
        },
        p.member);
  return j;
}

template <class Options>
const Parameter<Options>* findParameter(std::span<const Parameter<Options>> table,
                                        const std::string& name) {
  for (const Parameter<Options>& p : table)
    if (name == p.name) return &p;
  return nullptr;
}

/// Sets parameter `name` of `o` from `text`. Throws std::invalid_argument naming the parameter
/// when the name is unknown, the text is not a value of its kind, or the value is out of range.
template <class Options>
void setParameter(std::span<const Parameter<Options>> table, Options& o, const std::string& name,
                  const std::string& text) {
  const Parameter<Options>* p = findParameter(table, name);
  if (!p) {
    std::string known;
    for (const Parameter<Options>& q : table) {
      if (!known.empty()) known += ", ";
      known += q.name;
    }
    throw std::invalid_argument("unknown parameter '" + name + "' (known: " + known + ")");
  }
  const auto bad = [&](const std::string& why) {
    return std::invalid_argument(name + ": '" + text + "' " + why);
  };
  std::visit(
      [&](const auto& m) {
        using M = std::decay_t<decltype(m)>;
        if constexpr (std::is_same_v<M, ChoiceMember<Options>>) {
          for (size_t i = 0; i < m.labels.size(); ++i)
            if (text == m.labels[i]) return m.set(o, int(i));
          throw bad("is not one of its choices");
        } else if constexpr (std::is_same_v<M, bool Options::*>) {
          if (text == "true" || text == "1" || text == "on") return void(o.*m = true);
          if (text == "false" || text == "0" || text == "off") return void(o.*m = false);
          throw bad("is not true or false");
        } else {
          size_t used = 0;
          double v = 0;
          try {
            v = std::stod(text, &used);
          } catch (const std::exception&) {
            used = 0;
          }
          if (used != text.size() || text.empty()) throw bad("is not a number");
          if (!(v >= p->lo && v <= p->hi)) throw bad("is outside " + parameterRange(*p));
          if constexpr (std::is_same_v<M, int Options::*>) {
            if (v != std::floor(v)) throw bad("is not a whole number");
            o.*m = int(v);
          } else {
            o.*m = v;
          }
        }
      },
      p->member);
}

}  // namespace ngpmpc
