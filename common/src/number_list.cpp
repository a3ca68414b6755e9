#include "ngpmpc/common/number_list.h"

#include <cmath>
#include <sstream>
#include <stdexcept>

namespace ngpmpc {

std::vector<double> parseNumberList(const std::string& text, const std::string& option) {
  std::vector<double> v;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    size_t used = 0;
    double x = 0;
    try {
      x = std::stod(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (item.empty() || used != item.size() || !std::isfinite(x))
      throw std::invalid_argument(option + ": '" + item + "' is not a finite number");
    v.push_back(x);
  }
  if (v.empty()) throw std::invalid_argument(option + ": expected comma-separated numbers");
  return v;
}

}  // namespace ngpmpc
