#pragma once
// Numbers for the command lines of the programs the tests start.

#include <Eigen/Core>
#include <cstdio>
#include <string>

namespace ngpmpc::test {

/// "a,b,c" with nine decimals, as --q0 and --goal take them.
inline std::string joinNumbers(const Eigen::VectorXd& v) {
  std::string s;
  for (int i = 0; i < v.size(); ++i) {
    char b[32];
    std::snprintf(b, sizeof(b), "%s%.9f", i ? "," : "", v[i]);
    s += b;
  }
  return s;
}

}  // namespace ngpmpc::test
