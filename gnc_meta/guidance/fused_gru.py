"""A drop-in replacement for a one-layer, batch_first ``nn.GRU`` whose training pass is fast on CPU.

Why: the PPO update runs forward + backward of the tiny recurrent trunks (input 50, hidden 38)
over chunks of T = 20 to 200 steps many times. ``nn.GRU`` on CPU does each time step as about 11
ATen operators forward and 25 backward, and with matrices this small the per-operator overhead,
not the arithmetic, is the cost. Here the whole sequence is one call into a small C++ extension
each way: the input projection of all T steps is one GEMM, each step is one BLAS call
``h @ W_hh^T`` plus one fused, vectorised pointwise loop; backward (hand-written) is per step one
pointwise loop plus one BLAS call for dh, then dx and the weight gradients as one large GEMM
each over all steps (bias gradients are summed in the pointwise loop). Internally the layout is
time-major and the hidden size is zero-padded to a multiple of 8 (no scalar loop tails).

Measured (benchmarks/bench_gru.py, one thread, I = 50, H = 38, forward + backward, loss = sum
of outputs; a shared 2-core Xeon): 3.1x to 3.5x faster than ``nn.GRU`` at B = 30 and 1.6x to
1.7x at B = 160, for T = 20, 60, 200. Outputs and gradients agree with nn.GRU to about 1e-7
relative in float32 (the float kernels use their own exp / tanh, accurate to about 1 ulp).

The extension is compiled on first use with ``torch.utils.cpp_extension.load_inline`` (needs g++
and ninja; about 7 s of compiler time: only ATen's core headers, no pybind11) and cached in
torch's extensions directory under a name hashing the sources, so later processes just load the
shared library (about 0.05 s, without ninja). If it cannot be built, or ``GNC_META_FUSED_GRU=0``
is set, ``FusedGRU`` computes with ``nn.GRU``'s own kernel (``torch._VF.gru``) instead, after one
warning; that path is also used whenever autograd is not needed (e.g. the T = 1 rollout steps),
so those results are exactly ``nn.GRU``'s.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
import threading
import time
import warnings

import torch
from torch import nn

ENV_VAR = "GNC_META_FUSED_GRU"

# Pointwise kernels, free of torch so that they can be compiled and checked on their own. The
# float versions use vectorisable Cephes-style exp / tanh (about 1 ulp); each kernel is built for
# the baseline ISA and, on x86, also for AVX2+FMA, picked at run time.
_CPP_KERNELS = r"""
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>

#define GNC_INLINE inline __attribute__((always_inline))

namespace gnc_gru {

GNC_INLINE float exp_(float x) {
  x = std::max(std::min(x, 88.0f), -87.0f);
  const float fx = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;  // round(x / ln 2)
  x = x - fx * 0.693359375f + fx * 2.12194440e-4f;
  const float z = x * x;
  const float y = (((((1.9875691500e-4f * x + 1.3981999507e-3f) * x + 8.3334519073e-3f) * x +
                     4.1665795894e-2f) * x + 1.6666665459e-1f) * x + 5.0000001201e-1f) * z + x + 1.0f;
  const uint32_t bits = static_cast<uint32_t>(static_cast<int32_t>(fx) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return y * scale;
}
GNC_INLINE float tanh_(float x) {
  const float a = std::fabs(x);
  const float big = std::copysign(1.0f - 2.0f / (exp_(a + a) + 1.0f), x);
  const float s = x * x;
  const float small = ((((-5.70498872745e-3f * s + 2.06390887954e-2f) * s - 5.37397155531e-2f) * s +
                        1.33314422036e-1f) * s - 3.33332819422e-1f) * s * x + x;
  return a < 0.625f ? small : big;
}
GNC_INLINE double exp_(double x) { return std::exp(x); }
GNC_INLINE double tanh_(double x) { return std::tanh(x); }
template <typename T> GNC_INLINE T sigmoid_(T v) { return T(1) / (T(1) + exp_(-v)); }

// Layouts are time-major and the hidden size padded to P (a multiple of 8, so that the rows
// have no scalar tail; the padding lanes stay exactly zero). Per step, for B rows:
// forward: gi = W_ih x + b_ih, gh = W_hh h (both 3P per row), h_prev (P) -> h (P) and
// gates (4P) = r, z, n, hn = W_hn h + b_hn.
template <typename T>
GNC_INLINE void fwd_row(int64_t P, const T* __restrict__ gi, const T* __restrict__ gh,
                        const T* __restrict__ bh, const T* __restrict__ hp, T* __restrict__ out,
                        T* __restrict__ g) {
  for (int64_t j = 0; j < P; ++j) {
    const T r = sigmoid_(gi[j] + gh[j] + bh[j]);
    const T z = sigmoid_(gi[P + j] + gh[P + j] + bh[P + j]);
    const T hn = gh[2 * P + j] + bh[2 * P + j];
    const T n = tanh_(gi[2 * P + j] + r * hn);
    out[j] = (hp[j] - n) * z + n;  // = (1 - z) n + z h, in nn.GRU's order
    g[j] = r; g[P + j] = z; g[2 * P + j] = n; g[3 * P + j] = hn;
  }
}

// backward: d = dh (carried) + dy is dL/dh_t; writes dL/d(gi) and dL/d(gh) (pre-activations,
// 3P per row), dh <- d z (the direct part of dL/dh_{t-1}; the caller adds dgh W_hh) and adds
// the bias gradients to acc (4P: r, z, n of gi, and n of gh).
template <typename T>
GNC_INLINE void bwd_row(int64_t P, const T* __restrict__ g, const T* __restrict__ hp,
                        const T* __restrict__ dy, T* __restrict__ dh, T* __restrict__ dgi,
                        T* __restrict__ dgh, T* __restrict__ acc_r, T* __restrict__ acc_z,
                        T* __restrict__ acc_n, T* __restrict__ acc_hn) {
  for (int64_t j = 0; j < P; ++j) {
    const T r = g[j], z = g[P + j], n = g[2 * P + j], hn = g[3 * P + j];
    const T d = dh[j] + dy[j];
    const T dan = d * (T(1) - z) * (T(1) - n * n);
    const T daz = d * (hp[j] - n) * z * (T(1) - z);
    const T dar = dan * hn * r * (T(1) - r);
    const T dhn = dan * r;
    dh[j] = d * z;
    dgi[j] = dar; dgi[P + j] = daz; dgi[2 * P + j] = dan;
    dgh[j] = dar; dgh[P + j] = daz; dgh[2 * P + j] = dhn;
    acc_r[j] += dar; acc_z[j] += daz; acc_n[j] += dan; acc_hn[j] += dhn;
  }
}

#define GNC_GRU_STEPS(SUFFIX, ATTR)                                                            \
  template <typename T>                                                                        \
  ATTR void fwd_step_##SUFFIX(int64_t B, int64_t P, const T* gi, const T* gh, const T* bh,     \
                              const T* hp, T* out, T* g) {                                     \
    for (int64_t b = 0; b < B; ++b)                                                            \
      fwd_row<T>(P, gi + b * 3 * P, gh + b * 3 * P, bh, hp + b * P, out + b * P, g + b * 4 * P);\
  }                                                                                            \
  template <typename T>                                                                        \
  ATTR void bwd_step_##SUFFIX(int64_t B, int64_t P, const T* g, const T* hp, const T* dy,      \
                              T* dh, T* dgi, T* dgh, T* acc) {                                 \
    for (int64_t b = 0; b < B; ++b)                                                            \
      bwd_row<T>(P, g + b * 4 * P, hp + b * P, dy + b * P, dh + b * P, dgi + b * 3 * P,        \
                 dgh + b * 3 * P, acc, acc + P, acc + 2 * P, acc + 3 * P);                     \
  }

GNC_GRU_STEPS(generic, )
#if defined(__x86_64__) || defined(__i386__)
GNC_GRU_STEPS(avx2, __attribute__((target("avx2,fma"))))
inline bool use_avx2() {
  static const bool ok = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return ok;
}
#else
inline bool use_avx2() { return false; }
#define fwd_step_avx2 fwd_step_generic
#define bwd_step_avx2 bwd_step_generic
#endif

template <typename T>
void fwd_step(int64_t B, int64_t P, const T* gi, const T* gh, const T* bh, const T* hp, T* out,
              T* g) {
  if (use_avx2()) fwd_step_avx2<T>(B, P, gi, gh, bh, hp, out, g);
  else fwd_step_generic<T>(B, P, gi, gh, bh, hp, out, g);
}
template <typename T>
void bwd_step(int64_t B, int64_t P, const T* g, const T* hp, const T* dy, T* dh, T* dgi, T* dgh,
              T* acc) {
  if (use_avx2()) bwd_step_avx2<T>(B, P, g, hp, dy, dh, dgi, dgh, acc);
  else bwd_step_generic<T>(B, P, g, hp, dy, dh, dgi, dgh, acc);
}

}  // namespace gnc_gru
"""

# The two torch operators (registered as torch.ops.<extension name>.gru_forward / gru_backward).
# Only ATen's core headers: no torch/extension.h or pybind11, which would triple the compile time.
_CPP_SOURCE = r"""
#include <ATen/core/Tensor.h>
#include <ATen/Dispatch.h>
#include <ATen/ops/addmm.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/mm.h>
#include <algorithm>
#include <torch/library.h>
#include <climits>
#include <vector>

using at::Tensor;

// The Fortran BLAS that libtorch_cpu exports (MKL, LP64) where it does; weak, so a torch without
// them still loads and the per-step products go through ATen instead.
extern "C" {
void sgemm_(const char*, const char*, const int*, const int*, const int*, const float*,
            const float*, const int*, const float*, const int*, const float*, float*,
            const int*) __attribute__((weak));
void dgemm_(const char*, const char*, const int*, const int*, const int*, const double*,
            const double*, const int*, const double*, const int*, const double*, double*,
            const int*) __attribute__((weak));
}

namespace {

inline bool have_blas(float*) { return sgemm_ != nullptr; }
inline bool have_blas(double*) { return dgemm_ != nullptr; }
inline void blas(char ta, char tb, int m, int n, int k, float alpha, const float* a, int lda,
                 const float* b, int ldb, float beta, float* c, int ldc) {
  sgemm_(&ta, &tb, &m, &n, &k, &alpha, a, &lda, b, &ldb, &beta, c, &ldc);
}
inline void blas(char ta, char tb, int m, int n, int k, double alpha, const double* a, int lda,
                 const double* b, int ldb, double beta, double* c, int ldc) {
  dgemm_(&ta, &tb, &m, &n, &k, &alpha, a, &lda, b, &ldb, &beta, c, &ldc);
}

// gh (B, 3P) = h_t (B, P) W_hh^T with W_hh padded to (3P, P); h_t = hs[t]
template <typename T>
void gemm_h(const Tensor& w, const Tensor& hs, int64_t t, Tensor& gh, bool use_blas) {
  const int64_t B = gh.size(0), G = gh.size(1), P = w.size(1);
  if (use_blas) {  // column-major: gh^T (G x B) = W (G x P) h^T (P x B)
    blas('T', 'N', int(G), int(B), int(P), T(1), w.data_ptr<T>(), int(P),
         hs.data_ptr<T>() + t * B * P, int(P), T(0), gh.data_ptr<T>(), int(G));
  } else {
    at::mm_out(gh, hs.select(0, t), w.t());
  }
}

// dh (B, P) += dgh[t] (B, 3P) W_hh
template <typename T>
void gemm_dh(const Tensor& w, const Tensor& dgh, int64_t t, Tensor& dh, bool use_blas) {
  const int64_t B = dh.size(0), P = dh.size(1), G = w.size(0);
  if (use_blas) {  // column-major: dh^T (P x B) += W^T (P x G) dgh_t^T (G x B)
    blas('N', 'N', int(P), int(B), int(G), T(1), w.data_ptr<T>(), int(P),
         dgh.data_ptr<T>() + t * B * G, int(G), T(1), dh.data_ptr<T>(), int(P));
  } else {
    dh.addmm_(dgh.select(0, t), w);
  }
}

inline int64_t padded(int64_t H) { return (H + 7) / 8 * 8; }

// (3H, C) gate-blocked rows -> (3P, Cp), zero elsewhere; and back
template <typename T>
void pad_gates(const T* src, int64_t H, int64_t C, T* dst, int64_t P, int64_t Cp) {
  std::fill(dst, dst + 3 * P * Cp, T(0));
  for (int64_t k = 0; k < 3; ++k)
    for (int64_t i = 0; i < H; ++i)
      std::copy(src + (k * H + i) * C, src + (k * H + i) * C + C, dst + (k * P + i) * Cp);
}
template <typename T>
void unpad_gates(const T* src, int64_t P, int64_t Cp, T* dst, int64_t H, int64_t C) {
  for (int64_t k = 0; k < 3; ++k)
    for (int64_t i = 0; i < H; ++i)
      std::copy(src + (k * P + i) * Cp, src + (k * P + i) * Cp + C, dst + (k * H + i) * C);
}

template <typename T>
Tensor pad_weight(const Tensor& w, int64_t H, int64_t P, int64_t Cp) {
  const int64_t C = w.dim() == 2 ? w.size(1) : 1;
  Tensor out = at::empty(w.dim() == 2 ? at::IntArrayRef{3 * P, Cp} : at::IntArrayRef{3 * P},
                         w.options());
  pad_gates<T>(w.data_ptr<T>(), H, C, out.data_ptr<T>(), P, Cp);
  return out;
}

void check(const Tensor& t, const Tensor& like, const char* name) {
  TORCH_CHECK(t.device().is_cpu(), "fused_gru: ", name, " must be on the CPU");
  TORCH_CHECK(t.scalar_type() == like.scalar_type(), "fused_gru: ", name, " has the wrong dtype");
  TORCH_CHECK(t.is_contiguous(), "fused_gru: ", name, " must be contiguous");
}

}  // namespace

// x (B, T, I), h0 (B, H) -> y (B, T, H), h_T (B, H) and, for backward, gates (T, B, 4P),
// hs (T + 1, B, P) = h_0 .. h_T, xt (T, B, I) = x time-major.
std::vector<Tensor> gru_forward(Tensor x, Tensor h0, Tensor w_ih, Tensor w_hh, Tensor b_ih,
                                Tensor b_hh) {
  check(x, x, "input");
  check(h0, x, "h0");
  check(w_ih, x, "weight_ih");
  check(w_hh, x, "weight_hh");
  check(b_ih, x, "bias_ih");
  check(b_hh, x, "bias_hh");
  TORCH_CHECK(x.dim() == 3 && h0.dim() == 2, "fused_gru: x must be (B, T, I) and h0 (B, H)");
  const int64_t B = x.size(0), L = x.size(1), I = x.size(2), H = h0.size(1), P = padded(H);
  TORCH_CHECK(h0.size(0) == B && w_ih.dim() == 2 && w_ih.size(0) == 3 * H && w_ih.size(1) == I &&
              w_hh.dim() == 2 && w_hh.size(0) == 3 * H && w_hh.size(1) == H &&
              b_ih.dim() == 1 && b_ih.numel() == 3 * H && b_hh.dim() == 1 &&
              b_hh.numel() == 3 * H && B > 0 && L > 0 && H > 0,
              "fused_gru: inconsistent shapes");
  Tensor xt = x.transpose(0, 1).contiguous();
  Tensor gates = at::empty({L, B, 4 * P}, x.options());
  Tensor hs = at::empty({L + 1, B, P}, x.options());
  Tensor gh = at::empty({B, 3 * P}, x.options());
  Tensor y, hT;
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "gru_forward", [&] {
    using T = scalar_t;
    const bool use_blas = have_blas((T*)nullptr) && B * 3 * P < INT_MAX;
    Tensor w_ih_p = pad_weight<T>(w_ih, H, P, I), w_hh_p = pad_weight<T>(w_hh, H, P, P);
    Tensor b_ih_p = pad_weight<T>(b_ih, H, P, 1), b_hh_p = pad_weight<T>(b_hh, H, P, 1);
    Tensor gi = at::addmm(b_ih_p, xt.view({L * B, I}), w_ih_p.t());  // all steps at once
    T* hs_p = hs.data_ptr<T>();
    for (int64_t b = 0; b < B; ++b) {
      std::copy(h0.data_ptr<T>() + b * H, h0.data_ptr<T>() + (b + 1) * H, hs_p + b * P);
      std::fill(hs_p + b * P + H, hs_p + (b + 1) * P, T(0));
    }
    const T* gi_p = gi.data_ptr<T>();
    T* g_p = gates.data_ptr<T>();
    for (int64_t t = 0; t < L; ++t) {
      gemm_h<T>(w_hh_p, hs, t, gh, use_blas);
      gnc_gru::fwd_step<T>(B, P, gi_p + t * B * 3 * P, gh.data_ptr<T>(), b_hh_p.data_ptr<T>(),
                           hs_p + t * B * P, hs_p + (t + 1) * B * P, g_p + t * B * 4 * P);
    }
    y = at::empty({B, L, H}, x.options());
    T* y_p = y.data_ptr<T>();
    for (int64_t b = 0; b < B; ++b)
      for (int64_t t = 0; t < L; ++t)
        std::copy(hs_p + ((t + 1) * B + b) * P, hs_p + ((t + 1) * B + b) * P + H,
                  y_p + (b * L + t) * H);
    hT = y.select(1, L - 1).clone();
  });
  return {y, hT, gates, hs, xt};
}

// -> dx (T, B, I) time-major, dh0, dW_ih, dW_hh, db_ih, db_hh (empty where not asked for)
std::vector<Tensor> gru_backward(Tensor dy, Tensor dhT, Tensor xt, Tensor hs, Tensor gates,
                                 Tensor w_ih, Tensor w_hh, bool need_dx, bool need_ih,
                                 bool need_hh) {
  check(dy, xt, "grad_output");
  check(dhT, xt, "grad_h_T");
  check(hs, xt, "hidden states");
  check(gates, xt, "gates");
  check(w_ih, xt, "weight_ih");
  check(w_hh, xt, "weight_hh");
  const int64_t L = gates.size(0), B = gates.size(1), P = gates.size(2) / 4;
  const int64_t H = w_hh.size(1), I = w_ih.size(1);
  TORCH_CHECK(dy.dim() == 3 && dy.size(0) == B && dy.size(1) == L && dy.size(2) == H &&
              dhT.dim() == 2 && dhT.size(0) == B && dhT.size(1) == H && P == padded(H) &&
              hs.size(0) == L + 1 && xt.size(0) == L && xt.size(1) == B && xt.size(2) == I,
              "fused_gru: inconsistent gradient shapes");
  Tensor none = at::empty({0}, xt.options());
  Tensor dx = none, dh0, dw_ih = none, dw_hh = none, db_ih = none, db_hh = none;
  Tensor dgi = at::empty({L, B, 3 * P}, xt.options());
  Tensor dgh = at::empty({L, B, 3 * P}, xt.options());
  Tensor dyt = at::empty({L, B, P}, xt.options());
  Tensor dh = at::empty({B, P}, xt.options());  // dL/dh_t minus the dy_t term, carried back
  Tensor w_ih_p, w_hh_p;
  std::vector<double> bias_sum(4 * P, 0.0);
  AT_DISPATCH_FLOATING_TYPES(xt.scalar_type(), "gru_backward", [&] {
    using T = scalar_t;
    const bool use_blas = have_blas((T*)nullptr) && B * 3 * P < INT_MAX;
    w_ih_p = pad_weight<T>(w_ih, H, P, I);
    w_hh_p = pad_weight<T>(w_hh, H, P, P);
    const T* dy_p = dy.data_ptr<T>();
    T* dyt_p = dyt.data_ptr<T>();
    for (int64_t t = 0; t < L; ++t)
      for (int64_t b = 0; b < B; ++b) {
        T* row = dyt_p + (t * B + b) * P;
        std::copy(dy_p + (b * L + t) * H, dy_p + (b * L + t) * H + H, row);
        std::fill(row + H, row + P, T(0));
      }
    T* dh_p = dh.data_ptr<T>();
    for (int64_t b = 0; b < B; ++b) {
      std::copy(dhT.data_ptr<T>() + b * H, dhT.data_ptr<T>() + (b + 1) * H, dh_p + b * P);
      std::fill(dh_p + b * P + H, dh_p + (b + 1) * P, T(0));
    }
    const T* hs_p = hs.data_ptr<T>();
    const T* g_p = gates.data_ptr<T>();
    T* dgi_p = dgi.data_ptr<T>();
    T* dgh_p = dgh.data_ptr<T>();
    std::vector<T> acc(4 * P);
    for (int64_t t = L - 1; t >= 0; --t) {
      std::fill(acc.begin(), acc.end(), T(0));
      gnc_gru::bwd_step<T>(B, P, g_p + t * B * 4 * P, hs_p + t * B * P, dyt_p + t * B * P, dh_p,
                           dgi_p + t * B * 3 * P, dgh_p + t * B * 3 * P, acc.data());
      gemm_dh<T>(w_hh_p, dgh, t, dh, use_blas);
      for (int64_t j = 0; j < 4 * P; ++j) bias_sum[j] += acc[j];
    }
    dh0 = at::empty({B, H}, xt.options());
    for (int64_t b = 0; b < B; ++b)
      std::copy(dh_p + b * P, dh_p + b * P + H, dh0.data_ptr<T>() + b * H);
    if (need_ih) {
      db_ih = at::empty({3 * H}, xt.options());
      for (int64_t k = 0; k < 3; ++k)
        for (int64_t i = 0; i < H; ++i) db_ih.data_ptr<T>()[k * H + i] = T(bias_sum[k * P + i]);
    }
    if (need_hh) {
      db_hh = at::empty({3 * H}, xt.options());
      for (int64_t k = 0; k < 3; ++k)
        for (int64_t i = 0; i < H; ++i)
          db_hh.data_ptr<T>()[k * H + i] = T(bias_sum[(k == 2 ? 3 : k) * P + i]);
    }
    // the weight gradients and dx: one large GEMM each over all steps
    if (need_dx) dx = at::mm(dgi.view({L * B, 3 * P}), w_ih_p).view({L, B, I});
    if (need_ih) {
      Tensor dwp = at::mm(dgi.view({L * B, 3 * P}).t(), xt.view({L * B, I}));  // (3P, I)
      dw_ih = at::empty({3 * H, I}, xt.options());
      unpad_gates<T>(dwp.data_ptr<T>(), P, I, dw_ih.data_ptr<T>(), H, I);
    }
    if (need_hh) {
      Tensor dwp = at::mm(dgh.view({L * B, 3 * P}).t(), hs.narrow(0, 0, L).view({L * B, P}));
      dw_hh = at::empty({3 * H, H}, xt.options());
      unpad_gates<T>(dwp.contiguous().data_ptr<T>(), P, P, dw_hh.data_ptr<T>(), H, H);
    }
  });
  return {dx, dh0, dw_ih, dw_hh, db_ih, db_hh};
}

#define GNC_FUSED_GRU_LIBRARY(ns, m) TORCH_LIBRARY(ns, m)
GNC_FUSED_GRU_LIBRARY(TORCH_EXTENSION_NAME, m) {
  m.def("gru_forward", &gru_forward);
  m.def("gru_backward", &gru_backward);
}
"""

# -fno-trapping-math lets the exp/tanh selects vectorise (torch itself is built with both flags).
_CFLAGS = ["-O3", "-fno-math-errno", "-fno-trapping-math"]

_lock = threading.Lock()
_ops = None  # (gru_forward, gru_backward) torch operator overloads, once loaded
_tried = False
_error: str | None = None  # why the extension is unavailable


def _ext_name() -> str:
    """Versioned by a hash of the sources, flags, torch and Python, so a change rebuilds."""
    key = "\0".join([_CPP_KERNELS, _CPP_SOURCE, " ".join(_CFLAGS), torch.__version__, sys.version])
    return "gnc_meta_fused_gru_" + hashlib.sha1(key.encode()).hexdigest()[:12]


_STALE_LOCK_S = 3600.0  # a build lock older than this was left by a killed build


def _build_dir(name: str) -> str | None:
    try:
        from torch.utils.cpp_extension import _get_build_directory
        return _get_build_directory(name, verbose=False)
    except Exception:
        return None


def _load_built(build_dir: str | None, name: str) -> bool:
    """Load an extension built by an earlier process without running ninja; False if none."""
    if build_dir is None:
        return False
    path = os.path.join(build_dir, name + ".so")
    if not os.path.isfile(path) or os.path.exists(os.path.join(build_dir, "lock")):
        return False  # not built, or being built by another process: let load_inline handle it
    try:
        torch.ops.load_library(path)
        return True
    except Exception:
        return False


def _clear_stale_lock(build_dir: str | None) -> None:
    """torch's build lock, if a killed build left it, would make load_inline wait forever."""
    if build_dir is None:
        return
    lock = os.path.join(build_dir, "lock")
    try:
        if time.time() - os.path.getmtime(lock) > _STALE_LOCK_S:
            os.remove(lock)
    except OSError:
        pass


def _build():
    name = _ext_name()
    build_dir = _build_dir(name)
    if not _load_built(build_dir, name):
        from torch.utils.cpp_extension import load_inline
        _clear_stale_lock(build_dir)
        load_inline(name=name, cpp_sources=[_CPP_KERNELS, _CPP_SOURCE], extra_cflags=_CFLAGS,
                    is_python_module=False, no_implicit_headers=True, verbose=False)
    ns = getattr(torch.ops, name)
    return ns.gru_forward.default, ns.gru_backward.default


def _extension():
    """The compiled operators, building them on first use; None when unavailable (one warning)."""
    global _ops, _tried, _error
    if _tried:
        return _ops
    with _lock:
        if not _tried:
            try:
                _ops = _build()
            except Exception as err:  # no compiler, no ninja, build or load error, ...
                _ops, _error = None, f"{type(err).__name__}: {err}"
                first = (_error.strip().splitlines() or [""])[0][:300]
                warnings.warn(f"FusedGRU: could not build its C++ extension, using nn.GRU's "
                              f"computation instead ({first})", RuntimeWarning, stacklevel=3)
            _tried = True
    return _ops


def available() -> bool:
    """Whether the fused C++ path can be used (builds the extension on first call).

    False when GNC_META_FUSED_GRU=0 or the extension could not be built."""
    if os.environ.get(ENV_VAR, "1").strip() == "0":
        return False
    return _extension() is not None


class FusedGRUFunction(torch.autograd.Function):
    """(x (B, T, I), h0 (B, H), w_ih, w_hh, b_ih, b_hh) -> (y (B, T, H), h_T (B, H)), float32/64 CPU."""

    @staticmethod
    def forward(ctx, x, h0, w_ih, w_hh, b_ih, b_hh):
        if _extension() is None:
            raise RuntimeError(f"FusedGRUFunction: the C++ extension is unavailable ({_error})")
        w_ih, w_hh = w_ih.contiguous(), w_hh.contiguous()
        y, h_t, gates, hs, xt = _ops[0](x.contiguous(), h0.contiguous(), w_ih, w_hh,
                                        b_ih.contiguous(), b_hh.contiguous())
        ctx.save_for_backward(xt, hs, gates, w_ih, w_hh)
        return y, h_t

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, dy, dh_t):
        xt, hs, gates, w_ih, w_hh = ctx.saved_tensors
        need = ctx.needs_input_grad
        dx, dh0, dw_ih, dw_hh, db_ih, db_hh = _ops[1](
            dy.contiguous(), dh_t.contiguous(), xt, hs, gates, w_ih, w_hh,
            need[0], need[2] or need[4], need[3] or need[5])
        return (dx.transpose(0, 1) if need[0] else None,  # (B, T, I) view, as nn.GRU's is
                dh0 if need[1] else None,
                dw_ih if need[2] else None, dw_hh if need[3] else None,
                db_ih if need[4] else None, db_hh if need[5] else None)


class FusedGRU(nn.Module):
    """``nn.GRU(input_size, hidden_size, batch_first=True)`` (one layer, with biases), with a fused
    C++ forward/backward when autograd is needed (training passes 1.6x to 3.5x faster on CPU).

    Same parameter names, shapes, registration order and initialisation as ``nn.GRU``, so state
    dicts (and optimiser states) are interchangeable; ``forward(x, h0=None) -> (y, h_T)`` with
    x (B, T, I) or unbatched (T, I), h0 (1, B, H) or (1, H)."""

    def __init__(self, input_size: int, hidden_size: int, batch_first: bool = True):
        super().__init__()
        if not batch_first:
            raise ValueError("FusedGRU supports batch_first=True only")
        self.input_size, self.hidden_size = int(input_size), int(hidden_size)
        self.num_layers, self.bias, self.batch_first = 1, True, True
        self.dropout, self.bidirectional, self.proj_size = 0.0, False, 0
        g = 3 * self.hidden_size
        self.weight_ih_l0 = nn.Parameter(torch.empty(g, self.input_size))
        self.weight_hh_l0 = nn.Parameter(torch.empty(g, self.hidden_size))
        self.bias_ih_l0 = nn.Parameter(torch.empty(g))
        self.bias_hh_l0 = nn.Parameter(torch.empty(g))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """nn.GRU's: every parameter U(-1/sqrt(H), 1/sqrt(H)), in registration order."""
        stdv = 1.0 / math.sqrt(self.hidden_size) if self.hidden_size > 0 else 0.0
        for weight in self.parameters():
            nn.init.uniform_(weight, -stdv, stdv)

    def extra_repr(self) -> str:
        return f"{self.input_size}, {self.hidden_size}, batch_first=True"

    def flatten_parameters(self) -> None:
        """A no-op, for code written for nn.GRU (there is nothing to flatten on the CPU)."""

    def _weights(self):
        return self.weight_ih_l0, self.weight_hh_l0, self.bias_ih_l0, self.bias_hh_l0

    def _fused_ok(self, x: torch.Tensor, h0: torch.Tensor) -> bool:
        if not torch.is_grad_enabled() or torch.compiler.is_compiling():  # torch.export traces nn.GRU's op
            return False
        weights = self._weights()
        if not (x.requires_grad or h0.requires_grad or any(w.requires_grad for w in weights)):
            return False
        if x.dtype not in (torch.float32, torch.float64) or x.device.type != "cpu" or x.is_sparse:
            return False
        if any(t.dtype != x.dtype or t.device != x.device for t in (h0, *weights)):
            return False
        if x.shape[0] == 0 or x.shape[1] == 0:
            return False
        return available()

    def forward(self, x: torch.Tensor, h0: torch.Tensor | None = None):
        unbatched = x.dim() == 2
        if unbatched:
            x = x.unsqueeze(0)
            if h0 is not None:
                if h0.dim() != 2:
                    raise RuntimeError(f"For unbatched 2-D input, hx should also be 2-D but got "
                                       f"{h0.dim()}-D tensor")
                h0 = h0.unsqueeze(1)
        elif x.dim() != 3:
            raise ValueError(f"FusedGRU: Expected input to be 2D or 3D, got {x.dim()}D instead")
        batch = x.shape[0]
        if x.shape[-1] != self.input_size:
            raise RuntimeError(f"input.size(-1) must be equal to input_size. Expected "
                               f"{self.input_size}, got {x.shape[-1]}")
        if h0 is None:
            h0 = torch.zeros(1, batch, self.hidden_size, dtype=x.dtype, device=x.device)
        elif tuple(h0.shape) != (1, batch, self.hidden_size):
            raise RuntimeError(f"Expected hidden size {(1, batch, self.hidden_size)}, got "
                               f"{list(h0.shape)}")
        if self._fused_ok(x, h0):
            y, h_t = FusedGRUFunction.apply(x, h0[0], *self._weights())
            h_t = h_t.unsqueeze(0)
        else:
            y, h_t = torch._VF.gru(x, h0, list(self._weights()), True, 1, 0.0, self.training,
                                   False, True)
        if unbatched:
            y, h_t = y.squeeze(0), h_t.squeeze(1)
        return y, h_t
