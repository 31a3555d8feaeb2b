/* libFuzzer target of the codec (core/asn_protocol.c); firmware/fuzz/run-fuzz builds and runs it.
 *
 * Each input is used three times: as the bytes between two delimiters given to asn_decode(); as
 * a frame body whose CRC is made right, COBS-encoded and decoded (so that every payload layout is
 * reached); and as a byte stream pushed through the receiver asn_rx one byte at a time, every
 * frame it returns decoded in turn. Oracles (abort() on a violation), besides ASan and UBSan:
 *   - an accepted frame's body carries a correct CRC-32, recomputed here bit by bit
 *     (docs/protocol.md sect. 3), and version 1;
 *   - re-encoding an accepted message gives the same body, and decoding that gives the same
 *     message (floats compared bit for bit, strings byte for byte);
 *   - a refusal at the type or payload check leaves the header fields set; a small body
 *     buffer changes nothing but refusing longer bodies at the length check;
 *   - the receiver never returns more than its capacity, nor a run holding a zero.
 */
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "asn_protocol.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

#define SMALL_CAP 64 /* a small board's body buffer, bytes */

static uint8_t body[ASN_MAX_FRAME_BYTES], body2[ASN_MAX_FRAME_BYTES], body3[ASN_MAX_FRAME_BYTES];
static uint8_t small[SMALL_CAP], raw[ASN_MAX_WIRE_BYTES * 4], wire2[ASN_MAX_WIRE_BYTES];
static uint8_t rx_buf[ASN_MAX_ENCODED_BYTES(ASN_MAX_FRAME_BYTES)];

static void violation(const char *what) {
  fprintf(stderr, "fuzz_decode: oracle violated: %s\n", what);
  abort();
}

static uint32_t crc32_bitwise(const uint8_t *p, size_t n) {
  uint32_t crc = 0xFFFFFFFFu;
  int k;
  while (n--) {
    crc ^= *p++;
    for (k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  return crc ^ 0xFFFFFFFFu;
}

static int same_str(asn_str a, asn_str b) {
  return a.len == b.len && (a.len == 0 || memcmp(a.p, b.p, a.len) == 0);
}

static int same_floats(const float *a, const float *b, size_t n) {
  return n == 0 || memcmp(a, b, n * sizeof *a) == 0; /* bit for bit: NaN payloads included */
}

/* The two decoded messages say the same thing, field by field. */
static int same_message(const asn_message *a, const asn_message *b) {
  uint8_t i;
  if (a->type != b->type || a->seq != b->seq || a->time_us != b->time_us) return 0;
  switch (a->type) {
  case ASN_HELLO:
    if (a->u.hello.rate_hz != b->u.hello.rate_hz ||
        a->u.hello.host_timeout_ms != b->u.hello.host_timeout_ms ||
        a->u.hello.sensors != b->u.hello.sensors || a->u.hello.commands != b->u.hello.commands ||
        !same_str(a->u.hello.name, b->u.hello.name) ||
        !same_str(a->u.hello.firmware, b->u.hello.firmware) || a->u.hello.n != b->u.hello.n)
      return 0;
    for (i = 0; i < a->u.hello.n; i++) {
      const asn_hello_dof *x = &a->u.hello.dofs[i], *y = &b->u.hello.dofs[i];
      if (!same_str(x->name, y->name) ||
          !same_floats(&x->torque_limit_nm, &y->torque_limit_nm, 1) ||
          !same_floats(&x->position_min_rad, &y->position_min_rad, 1) ||
          !same_floats(&x->position_max_rad, &y->position_max_rad, 1) ||
          x->encoder_counts_per_rev != y->encoder_counts_per_rev)
        return 0;
    }
    return 1;
  case ASN_CONFIG_SET:
  case ASN_CONFIG:
    return a->u.config.k == b->u.config.k &&
           memcmp(a->u.config.key, b->u.config.key, a->u.config.k) == 0 &&
           same_floats(a->u.config.value, b->u.config.value, a->u.config.k);
  case ASN_CMD_TORQUE:
  case ASN_CMD_VELOCITY:
    return a->u.cmd.n == b->u.cmd.n && same_floats(a->u.cmd.value, b->u.cmd.value, a->u.cmd.n);
  case ASN_CMD_POSITION:
    return a->u.position.n == b->u.position.n &&
           same_floats(a->u.position.position_rad, b->u.position.position_rad, a->u.position.n) &&
           same_floats(a->u.position.speed_rad_s, b->u.position.speed_rad_s, a->u.position.n);
  case ASN_SAMPLE:
    return a->u.sample.ack_seq == b->u.sample.ack_seq && a->u.sample.status == b->u.sample.status &&
           a->u.sample.n == b->u.sample.n &&
           same_floats(a->u.sample.position_rad, b->u.sample.position_rad, a->u.sample.n) &&
           same_floats(a->u.sample.velocity_rad_s, b->u.sample.velocity_rad_s, a->u.sample.n) &&
           same_floats(a->u.sample.torque_nm, b->u.sample.torque_nm, a->u.sample.n);
  case ASN_FAULT:
    return a->u.fault.code == b->u.fault.code && a->u.fault.dof == b->u.fault.dof &&
           same_str(a->u.fault.message, b->u.fault.message);
  case ASN_ACK:
    return a->u.ack.seq == b->u.ack.seq && a->u.ack.type == b->u.ack.type &&
           a->u.ack.status == b->u.ack.status && same_str(a->u.ack.reason, b->u.ack.reason);
  case ASN_TRIAL:
    return a->u.trial.begin == b->u.trial.begin && a->u.trial.n == b->u.trial.n &&
           same_floats(a->u.trial.target_rad, b->u.trial.target_rad, a->u.trial.n);
  case ASN_CURSOR:
    return a->u.cursor.n == b->u.cursor.n &&
           same_floats(&a->u.cursor.rows[0][0], &b->u.cursor.rows[0][0], 4u * a->u.cursor.n);
  case ASN_PATIENT:
    return a->u.patient.length == b->u.patient.length &&
           (a->u.patient.length == 0 ||
            memcmp(a->u.patient.json, b->u.patient.json, a->u.patient.length) == 0);
  default: /* the empty payloads */
    return 1;
  }
}

/* One frame: the n bytes between two delimiters. */
static void check_frame(const uint8_t *in, size_t n) {
  asn_message m, m2;
  asn_decode_result r, r_small;
  long len;
  size_t out;
  r = asn_decode(in, n, body, sizeof body, &m);
  if (r > ASN_DECODE_PAYLOAD) violation("a result outside the enum");
  if (r == ASN_DECODE_TYPE || r == ASN_DECODE_PAYLOAD) {
    if (m.type != body[1] || m.seq != (uint16_t)(body[2] | (body[3] << 8)))
      violation("an answerable refusal without its header fields");
  }
  /* the same frame into a small body buffer: the same result, or LENGTH for a longer body */
  len = n <= sizeof raw ? asn_cobs_decode(in, n, raw) : -1;
  r_small = asn_decode(in, n, small, sizeof small, &m2);
  if (len > SMALL_CAP && (r == ASN_DECODE_OK || r >= ASN_DECODE_CRC)) { /* past check 2 */
    if (r_small != ASN_DECODE_LENGTH) violation("a small buffer took a longer body");
  } else if (n <= sizeof raw && r_small != r) {
    violation("a small buffer changed the result");
  }
  if (r != ASN_DECODE_OK) return;

  /* accepted: a sound body (COBS-decoded independently into raw) of version 1 */
  if (len < ASN_MIN_BODY_BYTES || len > ASN_MAX_FRAME_BYTES) violation("a body of a bad length");
  if (memcmp(raw, body, (size_t)len) != 0) violation("the body is not the COBS-decoded frame");
  if (crc32_bitwise(raw, (size_t)len - 4u) !=
      ((uint32_t)raw[len - 4] | ((uint32_t)raw[len - 3] << 8) | ((uint32_t)raw[len - 2] << 16) |
       ((uint32_t)raw[len - 1] << 24)))
    violation("a frame with a wrong CRC accepted");
  if (raw[0] != ASN_PROTOCOL_VERSION) violation("a frame of another version accepted");

  /* round trip: the same body again, and the same message from it */
  out = asn_encode(&m, body2, sizeof body2, wire2, sizeof wire2);
  if (out < 2 || wire2[out - 1] != 0x00) violation("an accepted message does not encode");
  if (memchr(wire2, 0, out - 1) != NULL) violation("a zero inside an encoded frame");
  if (out - 1u > ASN_MAX_ENCODED_BYTES((size_t)len)) violation("encoding longer than its bound");
  if (asn_cobs_decode(wire2, out - 1u, body3) != len || memcmp(body3, raw, (size_t)len) != 0)
    violation("re-encoding gives another body");
  r = asn_decode(wire2, out - 1u, body3, sizeof body3, &m2);
  if (r != ASN_DECODE_OK) violation("a re-encoded message is refused");
  if (!same_message(&m, &m2)) violation("a re-encoded message decodes to another message");
}

/* The input as a frame body whose last four bytes are replaced by its correct CRC, so that the
 * payload checks see every layout, not only those whose CRC the fuzzer happened to match. */
static void check_body(const uint8_t *data, size_t size) {
  static uint8_t b[ASN_MAX_FRAME_BYTES + 1], w[ASN_MAX_WIRE_BYTES + 1];
  uint32_t crc;
  size_t n;
  int k;
  if (size < ASN_MIN_BODY_BYTES || size > sizeof b) return;
  memcpy(b, data, size);
  crc = crc32_bitwise(b, size - 4u);
  for (k = 0; k < 4; k++) b[size - 4u + (size_t)k] = (uint8_t)(crc >> (8 * k));
  n = asn_cobs_encode(b, size, w);
  check_frame(w, n);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
  asn_rx rx;
  size_t k;
  check_frame(data, size); /* the whole input as one frame */
  check_body(data, size);  /* the whole input as a body with its CRC made right */
  asn_rx_init(&rx, rx_buf, sizeof rx_buf); /* the input as a stream, then one more delimiter */
  for (k = 0; k <= size; k++) {
    int got = asn_rx_push(&rx, k < size ? data[k] : 0x00);
    if (got == 1) {
      if (rx.len == 0 || rx.len > rx.cap) violation("the receiver returned a bad length");
      if (memchr(rx.buf, 0, rx.len) != NULL) violation("the receiver returned a zero");
      check_frame(rx.buf, rx.len);
    } else if (got != 0 && got != -1) {
      violation("asn_rx_push returned something other than -1, 0, 1");
    }
  }
  return 0;
}
