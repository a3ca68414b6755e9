#include "ngpmpc/sim/winding_number.h"

#include <algorithm>
#include <cmath>
#include <numeric>

namespace ngpmpc::sim {

namespace {
constexpr int kLeafSize = 8;
}

WindingNumber::WindingNumber(const TriangleMesh& mesh, double beta) : beta_(beta) {
  for (const Eigen::Vector3i& t : mesh.triangles) {
    v0_.push_back(mesh.vertices[t[0]].cast<double>());
    v1_.push_back(mesh.vertices[t[1]].cast<double>());
    v2_.push_back(mesh.vertices[t[2]].cast<double>());
  }
  order_.resize(v0_.size());
  std::iota(order_.begin(), order_.end(), 0);
  nodes_.reserve(2 * v0_.size() / kLeafSize + 2);
  if (!v0_.empty()) build(0, int(v0_.size()));
}

int WindingNumber::build(int first, int count) {
  const int index = int(nodes_.size());
  nodes_.emplace_back();
  Eigen::Vector3d area_normal = Eigen::Vector3d::Zero(), weighted = Eigen::Vector3d::Zero();
  Eigen::AlignedBox3d box;
  double area_sum = 0;
  for (int n = first; n < first + count; ++n) {
    const int t = order_[n];
    const Eigen::Vector3d an = 0.5 * (v1_[t] - v0_[t]).cross(v2_[t] - v0_[t]);
    const double area = an.norm();
    area_normal += an;
    weighted += area * (v0_[t] + v1_[t] + v2_[t]) / 3.0;
    area_sum += area;
    box.extend(v0_[t]);
    box.extend(v1_[t]);
    box.extend(v2_[t]);
  }
  Node node;
  node.area_normal = area_normal;
  node.centre = area_sum > 0 ? Eigen::Vector3d(weighted / area_sum) : box.center();
  for (int n = first; n < first + count; ++n) {
    const int t = order_[n];
    node.radius = std::max({node.radius, (v0_[t] - node.centre).norm(),
                            (v1_[t] - node.centre).norm(), (v2_[t] - node.centre).norm()});
  }
  node.first = first;
  node.count = count;
  if (count > kLeafSize) {
    int axis;
    box.sizes().maxCoeff(&axis);
    const int mid = first + count / 2;
    std::nth_element(order_.begin() + first, order_.begin() + mid, order_.begin() + first + count,
                     [&](int a, int b) {
                       return v0_[a][axis] + v1_[a][axis] + v2_[a][axis] <
                              v0_[b][axis] + v1_[b][axis] + v2_[b][axis];
                     });
    node.left = build(first, mid - first);
    node.right = build(mid, first + count - mid);
  }
  nodes_[index] = node;
  return index;
}

double WindingNumber::solidAngle(int t, const Eigen::Vector3d& p) const {
  // Van Oosterom and Strackee (1983): the signed solid angle of a triangle seen from p.
  const Eigen::Vector3d a = v0_[t] - p, b = v1_[t] - p, c = v2_[t] - p;
  const double la = a.norm(), lb = b.norm(), lc = c.norm();
  const double det = a.dot(b.cross(c));
  const double den = la * lb * lc + a.dot(b) * lc + a.dot(c) * lb + b.dot(c) * la;
  return 2.0 * std::atan2(det, den);
}

double WindingNumber::evaluate(int index, const Eigen::Vector3d& p, double beta) const {
  const Node& node = nodes_[index];
  const Eigen::Vector3d d = node.centre - p;
  const double dist = d.norm();
  if (dist > beta * node.radius) return node.area_normal.dot(d) / (dist * dist * dist);
  if (node.left < 0) {
    double sum = 0;
    for (int n = node.first; n < node.first + node.count; ++n) sum += solidAngle(order_[n], p);
    return sum;
  }
  return evaluate(node.left, p, beta) + evaluate(node.right, p, beta);
}

double WindingNumber::evaluate(const Eigen::Vector3d& p, double beta) const {
  if (nodes_.empty()) return 0.0;
  return evaluate(0, p, beta) / (4.0 * M_PI);
}

bool WindingNumber::inside(const Eigen::Vector3d& p) const {
  const double coarse = evaluate(p, 2.0);
  if (std::abs(coarse - 0.5) > 0.2) return coarse > 0.5;
  return evaluate(p, beta_) > 0.5;
}

double WindingNumber::exact(const Eigen::Vector3d& p) const {
  double sum = 0;
  for (int t = 0; t < int(v0_.size()); ++t) sum += solidAngle(t, p);
  return sum / (4.0 * M_PI);
}

}  // namespace ngpmpc::sim
