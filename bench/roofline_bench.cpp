// The bounds of this machine that the trainer's stages run against, each measured with a small
// loop of the stage's own kind, on one core and on all of them (each thread on its own data):
//
//   - FP32 fused multiply-add throughput (16 independent vector accumulators);
//   - bf16 dot-product throughput (VDPBF16PS), where the CPU has AVX-512 BF16;
//   - random reads of table rows of one hash level (2^19 rows of 2 features, 8 bytes, 4 MiB: the
//     default; and of 4 features, 16 bytes, 8 MiB), in groups of 16 samples x 8 corners with a
//     prefetch one group ahead, as the encoding reads;
//   - random read-modify-writes of such rows (the encoding's backward);
//   - streaming: four arrays read and written in place (sparse Adam's parameters, moments and
//     gradients).
//
//   roofline_bench [--seconds S]   (S per measurement, default 0.5)

#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#if defined(__AVX512BF16__)
#include <immintrin.h>
#endif

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <random>
#include <vector>

#include "bench_util.h"

using namespace ngpmpc;

namespace {

using Vec16 = float __attribute__((vector_size(64)));

double g_seconds = 0.5;

// Runs work(thread, repetitions) on `threads` threads at once until about g_seconds have
// passed; returns the repetitions per second summed over the threads.
template <typename Work>
double rate(int threads, Work&& work) {
  int64_t reps = 1;
  for (;;) {
    const double s = bench::seconds([&] {
      tbb::parallel_for(
          0, threads, [&](int t) { work(t, reps); }, tbb::static_partitioner());
    });
    if (s > g_seconds) return double(reps) * threads / s;
    reps *= 2;
  }
}

// FLOP per repetition: 16 accumulators x 16 lanes x 2, 256 times.
double fmaLoop(int64_t reps) {
  Vec16 acc[16];
  for (int i = 0; i < 16; ++i) acc[i] = Vec16{} + float(i);
  const Vec16 a = Vec16{} + 0.999f, b = Vec16{} + 1e-3f;
  for (int64_t r = 0; r < reps; ++r)
    for (int k = 0; k < 256; ++k)
      for (int i = 0; i < 16; ++i) acc[i] = acc[i] * a + b;
  float sum = 0;
  for (int i = 0; i < 16; ++i) sum += acc[i][0];
  return double(sum);
}
constexpr double kFmaFlopPerRep = 256.0 * 16 * 16 * 2;

#if defined(__AVX512BF16__)
// FLOP per repetition: 16 accumulators x 32 products x 2, 256 times.
double bf16Loop(int64_t reps) {
  __m512 acc[16];
  for (int i = 0; i < 16; ++i) acc[i] = _mm512_set1_ps(float(i));
  const __m512bh a = _mm512_cvtne2ps_pbh(_mm512_set1_ps(0.5f), _mm512_set1_ps(0.25f));
  const __m512bh b = _mm512_cvtne2ps_pbh(_mm512_set1_ps(1e-3f), _mm512_set1_ps(2e-3f));
  for (int64_t r = 0; r < reps; ++r)
    for (int k = 0; k < 256; ++k)
      for (int i = 0; i < 16; ++i) acc[i] = _mm512_dpbf16_ps(acc[i], a, b);
  float sum = 0;
  for (int i = 0; i < 16; ++i) {
    float lanes[16];
    _mm512_storeu_ps(lanes, acc[i]);
    sum += lanes[0];
  }
  return double(sum);
}
constexpr double kBf16FlopPerRep = 256.0 * 16 * 32 * 2;
#endif

constexpr int64_t kRows = int64_t(1) << 19;  // one hash level
constexpr int kGroup = 16, kCorners = 8;
constexpr int64_t kSamples = 1 << 14;  // per repetition

template <int kF>
struct Table {
  std::vector<float> rows = std::vector<float>(size_t(kRows) * kF, 1e-3f);
  std::vector<uint32_t> index;
  explicit Table(uint64_t seed) : index(size_t(kSamples) * kCorners) {
    std::mt19937_64 rng(seed);
    for (uint32_t& i : index) i = uint32_t(rng() & uint64_t(kRows - 1));
  }
};

// Rows per repetition: kSamples x kCorners, read (or read and written with kWrite).
template <bool kWrite, int kF>
double tableLoop(Table<kF>& t, int64_t reps) {
  float sum = 0;
  float* rows = t.rows.data();
  const uint32_t* index = t.index.data();
  for (int64_t r = 0; r < reps; ++r)
    for (int64_t s0 = 0; s0 < kSamples; s0 += kGroup) {
      if (s0 + kGroup < kSamples)
        for (int c = 0; c < kGroup * kCorners; ++c)
          __builtin_prefetch(rows + size_t(index[(s0 + kGroup) * kCorners + c]) * kF, kWrite);
      for (int q = 0; q < kGroup; ++q) {
        float acc[kF] = {};
        for (int c = 0; c < kCorners; ++c) {
          float* e = rows + size_t(index[(s0 + q) * kCorners + c]) * kF;
          for (int f = 0; f < kF; ++f) {
            if constexpr (kWrite)
              e[f] += 1e-7f;
            else
              acc[f] += 0.125f * e[f];
          }
        }
        sum += acc[0];
      }
    }
  return double(sum);
}
constexpr double kRowsPerRep = double(kSamples) * kCorners;

// Bytes per repetition: four arrays of kStream floats, each read and written.
constexpr int64_t kStream = int64_t(1) << 21;  // 8 MiB per array
struct Streams {
  std::vector<float> p = std::vector<float>(kStream, 0.5f), g = p, m = p, v = p;
};
double streamLoop(Streams& a, int64_t reps) {
  for (int64_t r = 0; r < reps; ++r)
    for (int64_t i = 0; i < kStream; ++i) {
      const float gi = a.g[i];
      a.g[i] = 0.5f * gi;
      a.m[i] = 0.9f * a.m[i] + 0.1f * gi;
      a.v[i] = 0.99f * a.v[i] + 0.01f * gi * gi;
      a.p[i] -= 1e-3f * a.m[i];
    }
  return double(a.p[0]);
}
constexpr double kStreamBytesPerRep = 4.0 * 2 * 4 * double(kStream);

}  // namespace

int main(int argc, char** argv) {
  for (int i = 1; i + 1 < argc; i += 2)
    if (!std::strcmp(argv[i], "--seconds")) g_seconds = std::atof(argv[i + 1]);
  bench::printMachine("roofline_bench");
  const int all = tbb::this_task_arena::max_concurrency();
  volatile double sink = 0;
  std::vector<Table<2>> tables2;
  std::vector<Table<4>> tables4;
  std::vector<Streams> streams(static_cast<size_t>(all));
  for (int t = 0; t < all; ++t) {
    tables2.emplace_back(uint64_t(t) + 1);
    tables4.emplace_back(uint64_t(t) + 1);
  }
  std::printf("| bound | 1 core | %d cores |\n| --- | --- | --- |\n", all);
  auto row = [&](const char* name, double scale, const char* unit, auto&& work) {
    const double one = rate(1, work) * scale, many = rate(all, work) * scale;
    std::printf("| %s | %.1f %s | %.1f %s |\n", name, one, unit, many, unit);
  };
  row("FP32 FMA (AVX-512)", kFmaFlopPerRep / 1e9, "GFLOP/s",
      [&](int, int64_t reps) { sink = sink + fmaLoop(reps); });
#if defined(__AVX512BF16__)
  row("bf16 dot products (VDPBF16PS)", kBf16FlopPerRep / 1e9, "GFLOP/s",
      [&](int, int64_t reps) { sink = sink + bf16Loop(reps); });
#else
  std::printf("| bf16 dot products | not built (no AVX-512 BF16) | |\n");
#endif
  row("random 8-byte row reads, 4 MiB table", kRowsPerRep / 1e6, "M rows/s",
      [&](int t, int64_t reps) { sink = sink + tableLoop<false>(tables2[size_t(t)], reps); });
  row("random 8-byte row read-modify-writes, 4 MiB table", kRowsPerRep / 1e6, "M rows/s",
      [&](int t, int64_t reps) { sink = sink + tableLoop<true>(tables2[size_t(t)], reps); });
  row("random 16-byte row reads, 8 MiB table", kRowsPerRep / 1e6, "M rows/s",
      [&](int t, int64_t reps) { sink = sink + tableLoop<false>(tables4[size_t(t)], reps); });
  row("random 16-byte row read-modify-writes, 8 MiB table", kRowsPerRep / 1e6, "M rows/s",
      [&](int t, int64_t reps) { sink = sink + tableLoop<true>(tables4[size_t(t)], reps); });
  row("streaming, 4 arrays of 8 MiB read and written", kStreamBytesPerRep / 1e9, "GB/s",
      [&](int t, int64_t reps) { sink = sink + streamLoop(streams[size_t(t)], reps); });
  return 0;
}
