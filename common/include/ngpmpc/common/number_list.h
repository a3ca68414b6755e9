#pragma once
// Comma-separated numbers from the command line ("0.5,0.1,0.1").

#include <string>
#include <vector>

namespace ngpmpc {

/// Parses `text`; throws std::invalid_argument naming `option` and the item that is not a
/// finite number.
std::vector<double> parseNumberList(const std::string& text, const std::string& option);

}  // namespace ngpmpc
