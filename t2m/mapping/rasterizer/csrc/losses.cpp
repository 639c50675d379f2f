// The masked L1 of the mapper's photometric and depth terms (t2m/mapping/losses.py, masked_l1)
// in one pass: sum over the masked pixels of |pred - target| over its C channels, and
// s = sign(pred - target) * mask, the loss's gradient up to the scalar 1 / n, for the backward.
//
// channels: 1 or 3 (2 is returned otherwise). The pixels are split into n_chunks static chunks;
// each chunk's sum is accumulated in blocks of 256 pixels in S, the blocks in double,
// and written to sums[chunk] (the caller adds them in chunk order: bitwise reproducible for a
// given thread count), its mask count to counts[chunk].

#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <exception>

namespace {

constexpr int64_t BLOCK = 256;  // pixels summed in S (vectorised) before they enter the double sum

template <typename S, int C>
void chunk_l1(const S* pred, const S* target, const uint8_t* mask, int64_t begin, int64_t end, S* sign_mask,
              double* sum_out, int64_t* count_out) {
  double sum = 0;
  int64_t count = 0;
  for (int64_t b0 = begin; b0 < end; b0 += BLOCK) {
    const int64_t b1 = std::min(end, b0 + BLOCK);
    S part = 0;
    int64_t n = 0;
#pragma omp simd reduction(+ : part, n)
    for (int64_t i = b0; i < b1; ++i) {
      const bool on = mask[i] != 0;
      const S m = on ? S(1) : S(0);
      n += on;
      for (int c = 0; c < C; ++c) {
        const int64_t j = i * C + c;
        const S d = pred[j] - target[j];
        const S sg = d > S(0) ? S(1) : (d < S(0) ? S(-1) : S(0));
        sign_mask[j] = sg * m;
        part += std::fabs(d) * m;
      }
    }
    sum += static_cast<double>(part);
    count += n;
  }
  *sum_out = sum;
  *count_out = count;
}

template <typename S>
int masked_l1(const S* pred, const S* target, const uint8_t* mask, int64_t n_pixels, int32_t channels,
              int32_t n_chunks, S* sign_mask, double* sums, int64_t* counts) {
  if (channels != 1 && channels != 3) return 2;
  try {
    at::parallel_for(0, n_chunks, 1, [&](int64_t cb, int64_t ce) {
      for (int64_t chunk = cb; chunk < ce; ++chunk) {
        const int64_t begin = n_pixels * chunk / n_chunks, end = n_pixels * (chunk + 1) / n_chunks;
        if (channels == 3)
          chunk_l1<S, 3>(pred, target, mask, begin, end, sign_mask, sums + chunk, counts + chunk);
        else
          chunk_l1<S, 1>(pred, target, mask, begin, end, sign_mask, sums + chunk, counts + chunk);
      }
    });
    return 0;
  } catch (const std::exception&) {
    return 1;
  }
}

}  // namespace

extern "C" {

int t2m_masked_l1_f32(const float* pred, const float* target, const uint8_t* mask, int64_t n_pixels,
                      int32_t channels, int32_t n_chunks, float* sign_mask, double* sums, int64_t* counts) {
  return masked_l1<float>(pred, target, mask, n_pixels, channels, n_chunks, sign_mask, sums, counts);
}

int t2m_masked_l1_f64(const double* pred, const double* target, const uint8_t* mask, int64_t n_pixels,
                      int32_t channels, int32_t n_chunks, double* sign_mask, double* sums, int64_t* counts) {
  return masked_l1<double>(pred, target, mask, n_pixels, channels, n_chunks, sign_mask, sums, counts);
}

}  // extern "C"
