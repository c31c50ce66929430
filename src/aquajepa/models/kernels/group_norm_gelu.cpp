// GroupNorm followed by exact (erf) GELU on channels-last activations, forward and backward.
//
// Why: on CPUs whose convolutions run on AMX (oneDNN brgconv), activations want to stay NHWC, but
// PyTorch's NHWC GroupNorm backward is ~10x slower than its NCHW one and the NCHW <-> NHWC copies
// around every convolution cost as much as the convolutions' arithmetic. One fused pass keeps the
// whole image encoder channels-last. See docs/training.md ("Throughput").
//
// Layout: x is (B, HW, C) contiguous (a channels-last (B, C, H, W) tensor permuted to (B, H, W, C)).
// Each sample is processed by one thread with a fixed summation order, so results are bitwise
// identical for any number of threads. Arithmetic is float32 (group statistics are combined in
// double); bf16 inputs are widened on load and rounded to nearest-even on store. The loops are written branch-free over
// the contiguous channel axis so that the compiler vectorizes them (-O3 -march=native).

#include <torch/extension.h>

#include <ATen/Parallel.h>

#include <bit>
#include <cmath>
#include <cstdint>
#include <tuple>
#include <vector>

namespace {

inline float widen(float v) { return v; }
// bf16 values travel as their raw bits (uint16_t): a plain integer load vectorizes, at::BFloat16 does not.
inline float widen(uint16_t v) {
  return std::bit_cast<float>(static_cast<uint32_t>(v) << 16);
}

// exp(x) for x <= 0 (Cephes expf: range reduction by ln 2, degree-5 polynomial, ~1 ulp).
inline float exp_nonpositive(float x) {
  x = x < -87.0f ? -87.0f : x;
  // Round x / ln 2 to the nearest integer with the 1.5 * 2^23 trick: std::floor does not vectorize
  // without -fno-trapping-math.
  const float n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
  const float r = x - n * 0.693359375f + n * 2.12194440e-4f;
  const float r2 = r * r;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r2 + r + 1.0f;
  return p * std::bit_cast<float>((static_cast<int32_t>(n) + 127) << 23);
}

constexpr float kInvSqrt2 = 0.70710678118654752f;
constexpr float kInvSqrt2Pi = 0.39894228040143268f;

// Phi(y) = 0.5 (1 + erf(y / sqrt 2)) via Abramowitz-Stegun 7.1.26 (|error| <= 1.5e-7), with the
// Gaussian factor exp(-y^2 / 2) it shares with the GELU derivative. Values are returned and
// bit-cast, never passed by address: an address-taken local inside an `omp simd` loop becomes a
// per-lane array and stops vectorization.
struct NormalCdf {
  float cdf;
  float gauss;
};

inline NormalCdf normal_cdf(float y) {
  const float u = std::fabs(y) * kInvSqrt2;
  const float t = 1.0f / (1.0f + 0.3275911f * u);
  float poly = 1.061405429f;
  poly = poly * t - 1.453152027f;
  poly = poly * t + 1.421413741f;
  poly = poly * t - 0.284496736f;
  poly = poly * t + 0.254829592f;
  poly *= t;
  const float e = exp_nonpositive(-u * u);
  const float erf_abs = 1.0f - poly * e;
  const float erf = y < 0.0f ? -erf_abs : erf_abs;
  return {0.5f * (1.0f + erf), e};
}

// GELU forward: erf as a rational function on [-4, 4] (the float erf of Eigen and XLA; |error| <=
// 5e-7 in float32), which needs no exp and is the cheaper of the two for the forward pass.
inline float gelu(float y) {
  float u = y * kInvSqrt2;
  u = u > 4.0f ? 4.0f : (u < -4.0f ? -4.0f : u);
  const float u2 = u * u;
  float p = -2.72614225801306e-10f;
  p = p * u2 + 2.77068142495902e-08f;
  p = p * u2 - 2.10102402082508e-06f;
  p = p * u2 - 5.69250639462346e-05f;
  p = p * u2 - 7.34990630326855e-04f;
  p = p * u2 - 2.95459980854025e-03f;
  p = p * u2 - 1.60960333262415e-02f;
  float q = -1.45660718464996e-05f;
  q = q * u2 - 2.13374055278905e-04f;
  q = q * u2 - 1.68282697438203e-03f;
  q = q * u2 - 7.37332916720468e-03f;
  q = q * u2 - 1.42647390514189e-02f;
  return 0.5f * y * (1.0f + u * p / q);
}

inline float gelu_derivative(float y) {
  const NormalCdf phi = normal_cdf(y);
  return phi.cdf + y * phi.gauss * kInvSqrt2Pi;
}

// bf16 store through a returned value for the same reason.
inline float store_value(float v, float) { return v; }
inline uint16_t store_value(float value, uint16_t) {
  const uint32_t bits = std::bit_cast<uint32_t>(value);
  const uint32_t rounded = (bits + 0x7FFFu + ((bits >> 16) & 1u)) >> 16;
  const bool is_nan = (bits & 0x7FFFFFFFu) > 0x7F800000u;  // keep NaN a NaN (the trainer checks for it)
  return static_cast<uint16_t>(is_nan ? 0x7FC0u : rounded);
}

// Per-channel float scratch. With the channel count known at compile time (kC > 0: the encoder's
// 32/64/96/128) it is a fixed array, the channel loops have constant trip counts and are fully
// unrolled into a few vector registers; kC == 0 handles any other count at run time.
template <int kC>
struct ChannelBuffer {
  explicit ChannelBuffer(int64_t) {}
  float values[kC] = {};
  float* data() { return values; }
};
template <>
struct ChannelBuffer<0> {
  explicit ChannelBuffer(int64_t channels) : values(channels, 0.0f) {}
  std::vector<float> values;
  float* data() { return values.data(); }
};

// One-pass statistics of one sample (HW x C), per group of C / groups consecutive channels: sums of
// x - k_c and (x - k_c)^2 with the shift k_c = the sample's first value of channel c (so the squares
// do not cancel catastrophically), combined per group in double. Writes the per-channel mean and rstd
// of the channel's group, and the per-group values for backward.
template <typename T, int kC>
void sample_stats(const T* x, int64_t hw, int64_t channels_arg, int64_t groups, double eps, float* mean_c,
                  float* rstd_c, float* mean_out, float* rstd_out) {
  const int64_t channels = kC > 0 ? kC : channels_arg;
  const int64_t per_group = channels / groups;
  const double count = static_cast<double>(hw * per_group);
  ChannelBuffer<kC> shift_buf(channels), block_sum_buf(channels), block_square_buf(channels);
  float* shift = shift_buf.data();
  float* block_sum = block_sum_buf.data();
  float* block_square = block_square_buf.data();
  std::vector<double> sum(channels, 0.0), square(channels, 0.0);
  for (int64_t c = 0; c < channels; ++c) shift[c] = widen(x[c]);
  // float32 sums over blocks of rows, added up in double: the rounding error stays that of a block.
  constexpr int64_t kBlock = 64;
  for (int64_t start = 0; start < hw; start += kBlock) {
    const int64_t stop = start + kBlock < hw ? start + kBlock : hw;
    for (int64_t c = 0; c < channels; ++c) block_sum[c] = block_square[c] = 0.0f;
    for (int64_t n = start; n < stop; ++n) {
      const T* row = x + n * channels;
#pragma omp simd
      for (int64_t c = 0; c < channels; ++c) {
        const float centred = widen(row[c]) - shift[c];
        block_sum[c] += centred;
        block_square[c] += centred * centred;
      }
    }
    for (int64_t c = 0; c < channels; ++c) {
      sum[c] += block_sum[c];
      square[c] += block_square[c];
    }
  }
  for (int64_t g = 0; g < groups; ++g) {
    const int64_t first = g * per_group, last = (g + 1) * per_group;
    double total = 0.0;
    for (int64_t c = first; c < last; ++c) total += sum[c] + static_cast<double>(hw) * shift[c];
    const double mean = total / count;
    double squares = 0.0;  // sum over the group of (x - mean)^2, channel by channel
    for (int64_t c = first; c < last; ++c) {
      const double offset = static_cast<double>(shift[c]) - mean;
      squares += square[c] + 2.0 * offset * sum[c] + static_cast<double>(hw) * offset * offset;
    }
    const double variance = squares > 0.0 ? squares / count : 0.0;
    const float rstd = static_cast<float>(1.0 / std::sqrt(variance + eps));
    for (int64_t c = first; c < last; ++c) {
      mean_c[c] = static_cast<float>(mean);
      rstd_c[c] = rstd;
    }
    mean_out[g] = static_cast<float>(mean);
    rstd_out[g] = rstd;
  }
}

template <typename T, int kC>
void forward_kernel(const T* x, const float* gamma, const float* beta, T* out, float* mean, float* rstd,
                    int64_t batch, int64_t hw, int64_t channels_arg, int64_t groups, double eps) {
  const int64_t channels = kC > 0 ? kC : channels_arg;
  at::parallel_for(0, batch, 1, [&](int64_t begin, int64_t end) {
    ChannelBuffer<kC> mean_buf(channels), rstd_buf(channels), scale_buf(channels), shift_buf(channels);
    float* a = scale_buf.data();
    float* d = shift_buf.data();
    for (int64_t b = begin; b < end; ++b) {
      const T* xb = x + b * hw * channels;
      T* ob = out + b * hw * channels;
      sample_stats<T, kC>(xb, hw, channels, groups, eps, mean_buf.data(), rstd_buf.data(), mean + b * groups,
                          rstd + b * groups);
      for (int64_t c = 0; c < channels; ++c) {
        a[c] = gamma[c] * rstd_buf.data()[c];
        d[c] = beta[c] - mean_buf.data()[c] * a[c];
      }
      for (int64_t n = 0; n < hw; ++n) {
        const T* row = xb + n * channels;
        T* out_row = ob + n * channels;
#pragma omp simd
        for (int64_t c = 0; c < channels; ++c) {
          const float y = widen(row[c]) * a[c] + d[c];
          out_row[c] = store_value(gelu(y), T{});
        }
      }
    }
  });
}

// dx = A_c dy + B_c x + C_c with dy = dL/d(norm output) (see docs/training.md for the algebra);
// also the per-sample partial sums of dgamma and dbeta, (B, C), reduced over B by the caller.
template <typename T, int kC>
void backward_kernel(const T* grad_out, const T* x, const float* gamma, const float* beta, const float* mean,
                     const float* rstd, T* grad_x, float* grad_gamma, float* grad_beta, int64_t batch, int64_t hw,
                     int64_t channels_arg, int64_t groups) {
  const int64_t channels = kC > 0 ? kC : channels_arg;
  const int64_t per_group = channels / groups;
  const float inv_count = 1.0f / static_cast<float>(hw * per_group);
  at::parallel_for(0, batch, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> dy(hw * channels);
    ChannelBuffer<kC> scale_buf(channels), shift_buf(channels), sum_dy_buf(channels), sum_dyx_buf(channels);
    ChannelBuffer<kC> coef_dy_buf(channels), coef_x_buf(channels), coef_1_buf(channels);
    float* a = scale_buf.data();
    float* d = shift_buf.data();
    float* s_dy = sum_dy_buf.data();
    float* s_dyx = sum_dyx_buf.data();
    float* ka = coef_dy_buf.data();
    float* kb = coef_x_buf.data();
    float* kc = coef_1_buf.data();
    for (int64_t b = begin; b < end; ++b) {
      const T* xb = x + b * hw * channels;
      const T* gb = grad_out + b * hw * channels;
      for (int64_t c = 0; c < channels; ++c) {
        const int64_t g = c / per_group;
        a[c] = gamma[c] * rstd[b * groups + g];
        d[c] = beta[c] - mean[b * groups + g] * a[c];
        s_dy[c] = 0.0f;
        s_dyx[c] = 0.0f;
      }
      for (int64_t n = 0; n < hw; ++n) {
        const T* row = xb + n * channels;
        const T* grow = gb + n * channels;
        float* dy_row = dy.data() + n * channels;
#pragma omp simd
        for (int64_t c = 0; c < channels; ++c) {
          const float xv = widen(row[c]);
          const float y = xv * a[c] + d[c];
          const float g = widen(grow[c]) * gelu_derivative(y);
          dy_row[c] = g;
          s_dy[c] += g;
          s_dyx[c] += g * xv;
        }
      }
      for (int64_t g = 0; g < groups; ++g) {
        const float r = rstd[b * groups + g];
        const float m = mean[b * groups + g];
        float m1 = 0.0f, m2 = 0.0f;  // means over the group of dxhat and dxhat * xhat
        for (int64_t c = g * per_group; c < (g + 1) * per_group; ++c) {
          const float dgamma = r * (s_dyx[c] - m * s_dy[c]);
          grad_gamma[b * channels + c] = dgamma;
          grad_beta[b * channels + c] = s_dy[c];
          m1 += gamma[c] * s_dy[c];
          m2 += gamma[c] * dgamma;
        }
        m1 *= inv_count;
        m2 *= inv_count;
        for (int64_t c = g * per_group; c < (g + 1) * per_group; ++c) {
          ka[c] = r * gamma[c];
          kb[c] = -r * r * m2;
          kc[c] = -r * m1 + r * r * m * m2;
        }
      }
      T* dxb = grad_x + b * hw * channels;
      for (int64_t n = 0; n < hw; ++n) {
        const T* row = xb + n * channels;
        const float* dy_row = dy.data() + n * channels;
        T* out_row = dxb + n * channels;
#pragma omp simd
        for (int64_t c = 0; c < channels; ++c) {
          out_row[c] = store_value(ka[c] * dy_row[c] + kb[c] * widen(row[c]) + kc[c], T{});
        }
      }
    }
  });
}

// Instantiate the kernels for the encoder's channel counts (constant trip counts) and any other.
#define AQUAJEPA_DISPATCH_CHANNELS(channels, KERNEL, ...) \
  switch (channels) {                                    \
    case 32: KERNEL<32>(__VA_ARGS__); break;             \
    case 64: KERNEL<64>(__VA_ARGS__); break;             \
    case 96: KERNEL<96>(__VA_ARGS__); break;             \
    case 128: KERNEL<128>(__VA_ARGS__); break;           \
    default: KERNEL<0>(__VA_ARGS__); break;              \
  }

template <typename T>
struct Kernels {
  template <int kC>
  static void forward(const T* x, const float* gamma, const float* beta, T* out, float* mean, float* rstd,
                      int64_t batch, int64_t hw, int64_t channels, int64_t groups, double eps) {
    forward_kernel<T, kC>(x, gamma, beta, out, mean, rstd, batch, hw, channels, groups, eps);
  }
  template <int kC>
  static void backward(const T* grad_out, const T* x, const float* gamma, const float* beta, const float* mean,
                       const float* rstd, T* grad_x, float* grad_gamma, float* grad_beta, int64_t batch, int64_t hw,
                       int64_t channels, int64_t groups) {
    backward_kernel<T, kC>(grad_out, x, gamma, beta, mean, rstd, grad_x, grad_gamma, grad_beta, batch, hw, channels,
                           groups);
  }
};

void check_inputs(const torch::Tensor& x, const torch::Tensor& gamma, const torch::Tensor& beta, int64_t groups) {
  TORCH_CHECK(x.device().is_cpu() && x.dim() == 4 && x.is_contiguous(),
              "group_norm_gelu: x must be a contiguous CPU tensor (B, H, W, C)");
  TORCH_CHECK(x.scalar_type() == torch::kFloat || x.scalar_type() == torch::kBFloat16,
              "group_norm_gelu: x must be float32 or bfloat16");
  const int64_t channels = x.size(3);
  TORCH_CHECK(groups > 0 && channels % groups == 0, "group_norm_gelu: channels must divide into groups");
  TORCH_CHECK(gamma.scalar_type() == torch::kFloat && beta.scalar_type() == torch::kFloat &&
                  gamma.is_contiguous() && beta.is_contiguous() && gamma.numel() == channels &&
                  beta.numel() == channels,
              "group_norm_gelu: weight and bias must be contiguous float32 (C,)");
}

uint16_t* bf16_bits(const torch::Tensor& t) { return reinterpret_cast<uint16_t*>(t.data_ptr<at::BFloat16>()); }

}  // namespace

// x (B, H, W, C) -> (out (B, H, W, C), mean (B, G), rstd (B, G)).
std::tuple<torch::Tensor, torch::Tensor, torch::Tensor> forward(const torch::Tensor& x, const torch::Tensor& gamma,
                                                                const torch::Tensor& beta, int64_t groups,
                                                                double eps) {
  check_inputs(x, gamma, beta, groups);
  const int64_t batch = x.size(0), hw = x.size(1) * x.size(2), channels = x.size(3);
  auto out = torch::empty_like(x);
  auto stat_options = x.options().dtype(torch::kFloat);
  auto mean = torch::empty({batch, groups}, stat_options);
  auto rstd = torch::empty({batch, groups}, stat_options);
  if (x.scalar_type() == torch::kBFloat16) {
    AQUAJEPA_DISPATCH_CHANNELS(channels, Kernels<uint16_t>::forward, bf16_bits(x), gamma.data_ptr<float>(),
                               beta.data_ptr<float>(), bf16_bits(out), mean.data_ptr<float>(),
                               rstd.data_ptr<float>(), batch, hw, channels, groups, eps)
  } else {
    AQUAJEPA_DISPATCH_CHANNELS(channels, Kernels<float>::forward, x.data_ptr<float>(), gamma.data_ptr<float>(),
                               beta.data_ptr<float>(), out.data_ptr<float>(), mean.data_ptr<float>(),
                               rstd.data_ptr<float>(), batch, hw, channels, groups, eps)
  }
  return {out, mean, rstd};
}

// -> (grad_x (B, H, W, C), grad_gamma per sample (B, C), grad_beta per sample (B, C)).
std::tuple<torch::Tensor, torch::Tensor, torch::Tensor> backward(const torch::Tensor& grad_out, const torch::Tensor& x,
                                                                 const torch::Tensor& gamma, const torch::Tensor& beta,
                                                                 const torch::Tensor& mean, const torch::Tensor& rstd,
                                                                 int64_t groups) {
  check_inputs(x, gamma, beta, groups);
  TORCH_CHECK(grad_out.sizes() == x.sizes() && grad_out.scalar_type() == x.scalar_type() &&
                  grad_out.is_contiguous(),
              "group_norm_gelu: grad_out must match x");
  const int64_t batch = x.size(0), hw = x.size(1) * x.size(2), channels = x.size(3);
  auto grad_x = torch::empty_like(x);
  auto options = x.options().dtype(torch::kFloat);
  auto grad_gamma = torch::empty({batch, channels}, options);
  auto grad_beta = torch::empty({batch, channels}, options);
  if (x.scalar_type() == torch::kBFloat16) {
    AQUAJEPA_DISPATCH_CHANNELS(channels, Kernels<uint16_t>::backward, bf16_bits(grad_out), bf16_bits(x),
                               gamma.data_ptr<float>(), beta.data_ptr<float>(), mean.data_ptr<float>(),
                               rstd.data_ptr<float>(), bf16_bits(grad_x), grad_gamma.data_ptr<float>(),
                               grad_beta.data_ptr<float>(), batch, hw, channels, groups)
  } else {
    AQUAJEPA_DISPATCH_CHANNELS(channels, Kernels<float>::backward, grad_out.data_ptr<float>(), x.data_ptr<float>(),
                               gamma.data_ptr<float>(), beta.data_ptr<float>(), mean.data_ptr<float>(),
                               rstd.data_ptr<float>(), grad_x.data_ptr<float>(), grad_gamma.data_ptr<float>(),
                               grad_beta.data_ptr<float>(), batch, hw, channels, groups)
  }
  return {grad_x, grad_gamma, grad_beta};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("forward", &forward, "GroupNorm + GELU forward, channels-last");
  m.def("backward", &backward, "GroupNorm + GELU backward, channels-last");
}
