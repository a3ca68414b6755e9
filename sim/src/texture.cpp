#include "ngpmpc/sim/texture.h"

#include <cmath>

namespace ngpmpc::sim {
namespace {

uint32_t hash(int x, int y, int z, uint32_t seed) {
  uint32_t h = seed * 0x9E3779B9u;
  h ^= uint32_t(x) * 0x85EBCA6Bu;
  h = (h ^ (h >> 13)) * 0xC2B2AE35u;
  h ^= uint32_t(y) * 0x27D4EB2Fu;
  h = (h ^ (h >> 15)) * 0x165667B1u;
  h ^= uint32_t(z) * 0x9E3779B1u;
  h = (h ^ (h >> 16)) * 0x85EBCA77u;
  return h ^ (h >> 13);
}

double unit(uint32_t h) { return (h & 0xFFFFFF) / double(0xFFFFFF); }

double fbm(const Eigen::Vector3d& p, uint32_t seed, int octaves) {
  double sum = 0, amp = 0.5, norm = 0;
  Eigen::Vector3d q = p;
  for (int o = 0; o < octaves; ++o) {
    sum += amp * valueNoise(q, seed + 101u * o);
    norm += amp;
    amp *= 0.5;
    q *= 2.03;
  }
  return sum / norm;
}

const struct {
  TextureKind kind;
  const char* name;
} kNames[] = {{TextureKind::kPlain, "plain"},     {TextureKind::kChecker, "checker"},
              {TextureKind::kStripes, "stripes"}, {TextureKind::kNoise, "noise"},
              {TextureKind::kWood, "wood"},       {TextureKind::kDots, "dots"},
              {TextureKind::kLabels, "labels"},   {TextureKind::kCharuco, "charuco"}};

}  // namespace

bool parseTexture(const std::string& name, TextureKind* kind) {
  for (const auto& n : kNames) {
    if (name == n.name) {
      *kind = n.kind;
      return true;
    }
  }
  return false;
}

const char* textureName(TextureKind kind) {
  for (const auto& n : kNames)
    if (n.kind == kind) return n.name;
  return "?";
}

double valueNoise(const Eigen::Vector3d& p, uint32_t seed) {
  const Eigen::Vector3d f = p.array().floor();
  const int x = int(f.x()), y = int(f.y()), z = int(f.z());
  Eigen::Vector3d t = p - f;
  t = t.array() * t.array() * (3.0 - 2.0 * t.array());  // smoothstep
  double c[2][2][2];
  for (int a = 0; a < 2; ++a)
    for (int b = 0; b < 2; ++b)
      for (int d = 0; d < 2; ++d) c[a][b][d] = unit(hash(x + a, y + b, z + d, seed));
  auto lerp = [](double u, double v, double s) { return u + (v - u) * s; };
  return lerp(lerp(lerp(c[0][0][0], c[1][0][0], t.x()), lerp(c[0][1][0], c[1][1][0], t.x()), t.y()),
              lerp(lerp(c[0][0][1], c[1][0][1], t.x()), lerp(c[0][1][1], c[1][1][1], t.x()), t.y()),
              t.z());
}

Eigen::Vector3d albedo(const Material& m, const Eigen::Vector3d& p) {
  const uint32_t s = m.seed;
  // A faint fine-grain variation on every texture keeps surfaces from being perfectly flat in
  // colour, as real surfaces are; it is part of the appearance, never of the geometry.
  const double grain = 0.92 + 0.16 * fbm(p / 0.004, s + 7u, 2);
  double mix = 0.0;  // 0 -> color, 1 -> color2
  switch (m.texture) {
    case TextureKind::kPlain:
    case TextureKind::kCharuco:  // drawn by the renderer
      break;
    case TextureKind::kChecker: {
      const double cell = 0.02;
      const int parity =
          int(std::floor(p.x() / cell) + std::floor(p.y() / cell) + std::floor(p.z() / cell)) & 1;
      mix = parity;
      break;
    }
    case TextureKind::kStripes: {
      const double period = 0.012 + 0.01 * unit(hash(1, 2, 3, s));
      const double tilt = 0.6 * (unit(hash(4, 5, 6, s)) - 0.5);
      mix = std::fmod(std::abs(p.z() + tilt * p.x()) / period, 1.0) < 0.5 ? 0.0 : 1.0;
      break;
    }
    case TextureKind::kNoise:
      mix = fbm(p / 0.015, s, 4);
      mix = std::clamp((mix - 0.3) / 0.4, 0.0, 1.0);
      break;
    case TextureKind::kWood: {
      const double r = std::hypot(p.x() + 0.3 * unit(hash(7, 8, 9, s)), p.z() + 0.05);
      const double rings = r / 0.006 + 4.0 * fbm(p * 20.0, s, 3);
      mix = 0.5 + 0.5 * std::sin(2 * M_PI * rings);
      break;
    }
    case TextureKind::kDots: {
      const double cell = 0.015;
      const Eigen::Vector3d q = p / cell;
      const Eigen::Vector3d c = q.array().floor() + 0.5;
      mix = (q - c).norm() < 0.32 ? 1.0 : 0.0;
      break;
    }
    case TextureKind::kLabels: {
      // A printed label: a band of blocky "text" between two plain bands.
      const double band = std::fmod(std::abs(p.z()) / 0.05, 1.0);
      if (band > 0.3 && band < 0.75) {
        const Eigen::Vector3d q(std::floor(p.x() / 0.004), std::floor(p.y() / 0.004),
                                std::floor(p.z() / 0.006));
        mix = unit(hash(int(q.x()), int(q.y()), int(q.z()), s)) < 0.45 ? 1.0 : 0.15;
      }
      break;
    }
  }
  const Eigen::Vector3d c = (1 - mix) * m.color + mix * m.color2;
  return (c * grain).cwiseMin(1.0).cwiseMax(0.0);
}

}  // namespace ngpmpc::sim
