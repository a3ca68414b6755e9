// Stage "specks" (ExtractionOptions::min_component_m3): small solid parts in the air are freed.
#include <cstdint>
#include <vector>

#include "extraction/stages.h"

namespace ngpmpc::recon::extraction {

// Frees the solid parts of `field` (negative) made of fewer than `min_voxels` face-connected
// voxels that do not reach the grid's bottom face: specks of density in the air. What rests on
// the table is connected to it, and the table fills the grid's bottom (the grid reaches below
// the table top). Returns the number of voxels freed.
int64_t removeSpecks(DenseGrid& field, int64_t min_voxels) {
  const Eigen::Vector3i d = field.spec().dims;
  std::vector<float>& v = field.values();
  std::vector<uint8_t> seen(v.size(), 0);
  std::vector<int64_t> stack, component;
  int64_t freed = 0;
  const int64_t sy = d.z(), sx = int64_t(d.y()) * d.z();
  for (int64_t start = 0; start < int64_t(v.size()); ++start) {
    if (seen[size_t(start)] || v[size_t(start)] >= 0) continue;
    component.clear();
    stack.assign(1, start);
    seen[size_t(start)] = 1;
    bool grounded = false;
    while (!stack.empty()) {
      const int64_t n = stack.back();
      stack.pop_back();
      component.push_back(n);
      const int i = int(n / sx), j = int((n / sy) % d.y()), k = int(n % sy);
      grounded |= k == 0;
      const int64_t next[6] = {i > 0 ? n - sx : -1, i + 1 < d.x() ? n + sx : -1,
                               j > 0 ? n - sy : -1, j + 1 < d.y() ? n + sy : -1,
                               k > 0 ? n - 1 : -1,  k + 1 < d.z() ? n + 1 : -1};
      for (const int64_t m : next)
        if (m >= 0 && !seen[size_t(m)] && v[size_t(m)] < 0) {
          seen[size_t(m)] = 1;
          stack.push_back(m);
        }
    }
    if (grounded || int64_t(component.size()) >= min_voxels) continue;
    for (const int64_t n : component) v[size_t(n)] = -v[size_t(n)];  // free, as far as it was solid
    freed += int64_t(component.size());
  }
  return freed;
}

}  // namespace ngpmpc::recon::extraction
