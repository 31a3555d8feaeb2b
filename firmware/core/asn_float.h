/* Float tests without libm (a board may have no FPU and no math library): the IEEE 754
 * binary32 bits of a float, finiteness, NaN, |x|, the quiet NaN of docs/protocol.md sect. 3.
 * Header-only, static inline, for the core's own files. */
#ifndef ASN_FLOAT_H
#define ASN_FLOAT_H

#include <stdint.h>
#include <string.h>

typedef char asn_float_is_binary32_[(sizeof(float) == 4 && sizeof(uint32_t) == 4) ? 1 : -1];

#define ASN_EXP_MASK 0x7f800000u

static inline uint32_t asn_bits_of(float x) {
  uint32_t u;
  memcpy(&u, &x, sizeof u);
  return u;
}

static inline float asn_float_of(uint32_t u) {
  float x;
  memcpy(&x, &u, sizeof x);
  return x;
}

static inline int asn_is_finite(float x) { return (asn_bits_of(x) & ASN_EXP_MASK) != ASN_EXP_MASK; }
static inline int asn_is_nan(float x) { return (asn_bits_of(x) & 0x7fffffffu) > ASN_EXP_MASK; }
static inline int asn_is_pos_inf(float x) { return asn_bits_of(x) == ASN_EXP_MASK; }
static inline float asn_abs_f(float x) { return asn_float_of(asn_bits_of(x) & 0x7fffffffu); }
static inline float asn_nan_f(void) { return asn_float_of(0x7fc00000u); }

#endif
