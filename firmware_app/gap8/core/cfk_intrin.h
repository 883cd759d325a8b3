/*
 * The only place the inference core may use processor intrinsics.
 *
 * With CFK_HAVE_XPULP defined (the GAP8 build, GreenWaves' GCC) the 4-way SIMD dot product and the clip
 * use the Xpulp builtins, as the PULP-NN kernels do. Otherwise (host, upstream RISC-V and ARM GCC) plain C
 * computes exactly the same integers, so every build gives bit-identical outputs.
 */
#ifndef CFK_INTRIN_H
#define CFK_INTRIN_H

#include <stdint.h>

#ifdef CFK_HAVE_XPULP
typedef uint8_t cfk_v4u __attribute__((vector_size(4)));
typedef int8_t cfk_v4s __attribute__((vector_size(4)));
#endif

/* sum_{i < n} x[i] * w[i] for uint8 activations and int8 weights (the caller keeps n <= 4096). */
static inline int32_t cfk_dot_u8i8(const uint8_t *x, const int8_t *w, unsigned n)
{
    int32_t acc = 0;
    unsigned i = 0;
#ifdef CFK_HAVE_XPULP
    /* GAP8 loads unaligned words in hardware. int __builtin_pulp_sdotusp4(v4u x, v4s y, int z) adds the dot
       product of 4 unsigned by 4 signed bytes to z (GAP SDK builtins reference). */
    for (; i + 4u <= n; i += 4u) {
        acc = __builtin_pulp_sdotusp4(*(const cfk_v4u *)(const void *)(x + i),
                                      *(const cfk_v4s *)(const void *)(w + i), acc);
    }
#endif
    for (; i < n; i++) {
        acc += (int32_t)x[i] * (int32_t)w[i];
    }
    return acc;
}

/* Saturate a requantized value to uint8 (the ReLU is the lower bound). */
static inline uint8_t cfk_clip_u8(int64_t v)
{
    if (v < 0) {
        return 0u;
    }
    return v > 255 ? 255u : (uint8_t)v;
}

#endif /* CFK_INTRIN_H */
