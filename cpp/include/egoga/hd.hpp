#pragma once
/// Host/device portability macros for code shared by the CPU loop and the CUDA kernels.
///
/// Every function marked EGOGA_HD is compiled twice: once by the host compiler and, when the
/// CUDA backend is built, once by nvcc for the device. Results agree bit for bit because both
/// builds disable floating-point contraction (host: -ffp-contract=off, device: --fmad=false), the
/// shared code uses only + - * / and comparisons on float/double, and every reduction is carried
/// out in integers (order-independent).

#if defined(__CUDACC__)
#define EGOGA_HD __host__ __device__ __forceinline__
#else
#define EGOGA_HD inline
#endif

#include <cstdint>
