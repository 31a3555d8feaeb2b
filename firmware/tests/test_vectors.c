/* The codec (core/asn_protocol.c) against the shared test vectors, tests/data/protocol_vectors.json
 * (docs/protocol.md sect. 9), the same file tests/test_protocol.py checks the Python codec with.
 *
 *   test_vectors tests/data/protocol_vectors.json
 *
 * For every valid vector: the frame decodes, every field equals the JSON message (floats bit for
 * bit, strings byte for byte, time_us as the exact u64), and the decoded message encodes to the
 * same bytes. Every invalid vector is refused, at the check of docs/protocol.md sect. 2 its reason
 * names. Then the COBS table and CRC check value of the document, the UTF-8 and identifier rules,
 * the receiver (resynchronization after noise, over-long runs) and the encoder's refusals.
 * One line per failure; exit status 1 on any.
 */
#include <cjson/cJSON.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "asn_protocol.h"

#if defined(__GNUC__)
#define PRINTF_LIKE __attribute__((format(printf, 1, 2)))
#else
#define PRINTF_LIKE
#endif

#define WIRE_MAX 4096 /* the longest hex the vectors may hold, bytes */

static int failures;
static const char *current = "setup"; /* the vector or check being run */

static void fail(const char *fmt, ...) PRINTF_LIKE;
static void fail(const char *fmt, ...) {
  va_list ap;
  failures++;
  printf("FAIL [%s]: ", current);
  va_start(ap, fmt);
  vprintf(fmt, ap);
  va_end(ap);
  printf("\n");
}

/* ------------------------------------------------------------------ names of the JSON file */

typedef struct {
  unsigned code;
  const char *name;
} name_code;

static const name_code type_names[] = {
    {ASN_HELLO, "HELLO"},           {ASN_HELLO_REQUEST, "HELLO_REQUEST"},
    {ASN_CONFIG_SET, "CONFIG_SET"}, {ASN_CONFIG_GET, "CONFIG_GET"},
    {ASN_CONFIG, "CONFIG"},         {ASN_CMD_TORQUE, "CMD_TORQUE"},
    {ASN_CMD_POSITION, "CMD_POSITION"}, {ASN_CMD_VELOCITY, "CMD_VELOCITY"},
    {ASN_CMD_STOP, "CMD_STOP"},     {ASN_CMD_RESET, "CMD_RESET"},
    {ASN_SAMPLE, "SAMPLE"},         {ASN_HEARTBEAT, "HEARTBEAT"},
    {ASN_FAULT, "FAULT"},           {ASN_ACK, "ACK"},
    {ASN_TRIAL, "TRIAL"},           {ASN_CURSOR, "CURSOR"},
    {ASN_PATIENT, "PATIENT"},       {0, NULL}};
static const name_code key_names[] = {{ASN_KEY_SAMPLE_RATE_HZ, "SAMPLE_RATE_HZ"},
                                      {ASN_KEY_HOST_TIMEOUT_S, "HOST_TIMEOUT_S"},
                                      {ASN_KEY_TORQUE_LIMIT_NM, "TORQUE_LIMIT_NM"},
                                      {ASN_KEY_STREAM, "STREAM"},
                                      {0, NULL}};
static const name_code fault_names[] = {{1, "HOST_TIMEOUT"}, {2, "SENSOR"},     {3, "ENCODER_JUMP"},
                                        {4, "OVER_TORQUE"},  {5, "BAD_FRAMES"}, {6, "INTERNAL"},
                                        {0, NULL}};
static const name_code status_names[] = {{ASN_ACK_OK, "OK"},
                                         {ASN_ACK_REFUSED, "REFUSED"},
                                         {ASN_ACK_BAD_VALUE, "BAD_VALUE"},
                                         {ASN_ACK_UNSUPPORTED, "UNSUPPORTED"},
                                         {0, NULL}};

/* The code of name in table, or -1. */
static long code_of(const name_code *table, const char *name) {
  for (; table->name != NULL; table++)
    if (strcmp(table->name, name) == 0) return (long)table->code;
  return -1;
}

/* ------------------------------------------------------------------ reading the JSON */

/* JSON numbers reach cJSON as doubles, which hold integers exactly only up to 2^53. Before
 * parsing, every integer literal of more than 15 digits (outside strings) is put in quotes, so
 * that json_u64() can read its digits exactly; every other token is copied unchanged. */
static char *quote_long_integers(const char *in, size_t n) {
  char *out = malloc(2 * n + 1); /* at worst two quotes per three characters */
  size_t i = 0, o = 0;
  if (out == NULL) return NULL;
  while (i < n) {
    char c = in[i];
    if (c == '"') { /* a string, escapes included, copied as it is */
      out[o++] = in[i++];
      while (i < n && in[i] != '"') {
        if (in[i] == '\\' && i + 1 < n) out[o++] = in[i++];
        out[o++] = in[i++];
      }
      if (i < n) out[o++] = in[i++];
    } else if (c == '-' || (c >= '0' && c <= '9')) {
      size_t start = i, digits = 0;
      int integer = 1;
      if (in[i] == '-') i++;
      while (i < n && ((in[i] >= '0' && in[i] <= '9') || in[i] == '.' || in[i] == 'e' ||
                       in[i] == 'E' || in[i] == '+' || in[i] == '-')) {
        if (in[i] >= '0' && in[i] <= '9') digits++;
        else integer = 0;
        i++;
      }
      if (integer && digits > 15) out[o++] = '"';
      memcpy(out + o, in + start, i - start);
      o += i - start;
      if (integer && digits > 15) out[o++] = '"';
    } else {
      out[o++] = in[i++];
    }
  }
  out[o] = '\0';
  return out;
}

/* An unsigned integer of at most max: a JSON number that is an exact integer. */
static int json_uint(const cJSON *item, double max, unsigned long *out) {
  double d;
  if (!cJSON_IsNumber(item)) return 0;
  d = item->valuedouble;
  if (!(d >= 0.0 && d <= max) || d != (double)(unsigned long)d) return 0;
  *out = (unsigned long)d;
  return 1;
}

/* A u64: a number below 2^53 (exact as a double), or the digits quote_long_integers() quoted. */
static int json_u64(const cJSON *item, uint64_t *out) {
  if (cJSON_IsString(item)) {
    const char *s = item->valuestring;
    uint64_t v = 0;
    if (*s == '\0') return 0;
    for (; *s; s++) {
      unsigned digit;
      if (*s < '0' || *s > '9') return 0;
      digit = (unsigned)(*s - '0');
      if (v > (UINT64_MAX - digit) / 10u) return 0; /* beyond 2^64 - 1 */
      v = v * 10u + digit;
    }
    *out = v;
    return 1;
  }
  if (cJSON_IsNumber(item)) {
    double d = item->valuedouble;
    if (!(d >= 0.0 && d < 9007199254740992.0) || d != (double)(uint64_t)d) return 0;
    *out = (uint64_t)d;
    return 1;
  }
  return 0;
}

/* The f32 bits a JSON float stands for: a number rounded to float32 (which must give it back
 * exactly: the file writes every float as the exact value of its f32), or "nan", "inf",
 * "-inf" (a NaN travels as the quiet NaN 0x7FC00000, sect. 3). */
static int json_f32_bits(const cJSON *item, uint32_t *bits) {
  if (cJSON_IsString(item)) {
    if (strcmp(item->valuestring, "nan") == 0) *bits = 0x7FC00000u;
    else if (strcmp(item->valuestring, "inf") == 0) *bits = 0x7F800000u;
    else if (strcmp(item->valuestring, "-inf") == 0) *bits = 0xFF800000u;
    else return 0;
    return 1;
  }
  if (cJSON_IsNumber(item)) {
    float f = (float)item->valuedouble;
    if ((double)f != item->valuedouble) return 0; /* not the exact value of a float32 */
    memcpy(bits, &f, sizeof *bits);
    return 1;
  }
  return 0;
}

static uint32_t bits_of(float f) {
  uint32_t b;
  memcpy(&b, &f, sizeof b);
  return b;
}

static int hex_digit(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

/* The bytes of a hex string into out (cap bytes); their count, or -1. */
static long from_hex(const char *hex, uint8_t *out, size_t cap) {
  size_t n = strlen(hex), i;
  if (n % 2 != 0 || n / 2 > cap) return -1;
  for (i = 0; i < n / 2; i++) {
    int hi = hex_digit(hex[2 * i]), lo = hex_digit(hex[2 * i + 1]);
    if (hi < 0 || lo < 0) return -1;
    out[i] = (uint8_t)(hi * 16 + lo);
  }
  return (long)(n / 2);
}

/* ------------------------------------------------------------------ field checks */

static const cJSON *member(const cJSON *obj, const char *key) {
  const cJSON *item = cJSON_GetObjectItemCaseSensitive(obj, key);
  if (item == NULL) fail("the JSON has no '%s'", key);
  return item;
}

static void expect_members(const cJSON *obj, int count, const char *what) {
  int have = cJSON_GetArraySize(obj);
  if (!cJSON_IsObject(obj) || have != count)
    fail("%s: the JSON has %d fields, the C message %d", what, have, count);
}

static void expect_uint(const cJSON *obj, const char *key, unsigned long value, double max) {
  const cJSON *item = member(obj, key);
  unsigned long want;
  if (item == NULL) return;
  if (!json_uint(item, max, &want)) fail("'%s' is not an integer of 0 to %.0f", key, max);
  else if (want != value) fail("%s: decoded %lu, the JSON says %lu", key, value, want);
}

static void expect_name(const cJSON *obj, const char *key, unsigned value, const name_code *t) {
  const cJSON *item = member(obj, key);
  long want;
  if (item == NULL) return;
  if (!cJSON_IsString(item) || (want = code_of(t, item->valuestring)) < 0)
    fail("'%s' is not a known name", key);
  else if ((unsigned long)want != value)
    fail("%s: decoded %u, the JSON says %s (%ld)", key, value, item->valuestring, want);
}

static void expect_text(const cJSON *obj, const char *key, const uint8_t *p, size_t len) {
  const cJSON *item = member(obj, key);
  if (item == NULL) return;
  if (!cJSON_IsString(item)) fail("'%s' is not a string", key);
  else if (strlen(item->valuestring) != len || (len > 0 && memcmp(item->valuestring, p, len) != 0))
    fail("%s: decoded %zu bytes that differ from the JSON's %zu", key, len,
         strlen(item->valuestring));
}

static void expect_float_item(const cJSON *item, float value, const char *key, int i) {
  uint32_t want;
  if (!json_f32_bits(item, &want)) fail("%s[%d] is not a float32 value", key, i);
  else if (want != bits_of(value))
    fail("%s[%d]: decoded bits 0x%08lx, the JSON's 0x%08lx", key, i,
         (unsigned long)bits_of(value), (unsigned long)want);
}

static void expect_float(const cJSON *obj, const char *key, float value) {
  const cJSON *item = member(obj, key);
  if (item != NULL) expect_float_item(item, value, key, 0);
}

/* obj[key] is an array of n floats equal to v[0], v[stride], ... */
static void expect_floats(const cJSON *obj, const char *key, const float *v, int n, int stride) {
  const cJSON *arr = member(obj, key);
  int i;
  if (arr == NULL) return;
  if (!cJSON_IsArray(arr) || cJSON_GetArraySize(arr) != n) {
    fail("%s: the JSON has %d values, the decoded message %d", key, cJSON_GetArraySize(arr), n);
    return;
  }
  for (i = 0; i < n; i++) expect_float_item(cJSON_GetArrayItem(arr, i), v[i * stride], key, i);
}

/* Every field of the decoded payload against the JSON's (names of asneeded.devices.protocol). */
static void check_payload(const cJSON *p, const asn_message *m) {
  int i, j;
  if (!cJSON_IsObject(p)) {
    fail("payload is not an object");
    return;
  }
  switch (m->type) {
  case ASN_HELLO: {
    const cJSON *dofs = member(p, "dofs");
    expect_members(p, 7, "HELLO");
    expect_uint(p, "rate_hz", m->u.hello.rate_hz, 65535.0);
    expect_uint(p, "host_timeout_ms", m->u.hello.host_timeout_ms, 65535.0);
    expect_uint(p, "sensors", m->u.hello.sensors, 255.0);
    expect_uint(p, "commands", m->u.hello.commands, 255.0);
    expect_text(p, "name", m->u.hello.name.p, m->u.hello.name.len);
    expect_text(p, "firmware", m->u.hello.firmware.p, m->u.hello.firmware.len);
    if (dofs == NULL) break;
    if (!cJSON_IsArray(dofs) || cJSON_GetArraySize(dofs) != m->u.hello.n) {
      fail("dofs: the JSON has %d, the decoded message %u", cJSON_GetArraySize(dofs),
           m->u.hello.n);
      break;
    }
    for (i = 0; i < m->u.hello.n; i++) {
      const cJSON *d = cJSON_GetArrayItem(dofs, i);
      const asn_hello_dof *dof = &m->u.hello.dofs[i];
      expect_members(d, 5, "HELLO dof");
      expect_text(d, "name", dof->name.p, dof->name.len);
      expect_float(d, "torque_limit_nm", dof->torque_limit_nm);
      expect_float(d, "position_min_rad", dof->position_min_rad);
      expect_float(d, "position_max_rad", dof->position_max_rad);
      expect_uint(d, "encoder_counts_per_rev", dof->encoder_counts_per_rev, 4294967295.0);
    }
    break;
  }
  case ASN_CONFIG_SET:
  case ASN_CONFIG: {
    const cJSON *values = member(p, "values"), *entry;
    expect_members(p, 1, "CONFIG");
    if (values == NULL) break;
    if (!cJSON_IsObject(values) || cJSON_GetArraySize(values) != m->u.config.k) {
      fail("values: the JSON has %d entries, the decoded message %u", cJSON_GetArraySize(values),
           m->u.config.k);
      break;
    }
    i = 0;
    cJSON_ArrayForEach(entry, values) { /* in wire order */
      long key = code_of(key_names, entry->string);
      if (key != (long)m->u.config.key[i])
        fail("values[%d]: decoded key %u, the JSON's %s", i, m->u.config.key[i], entry->string);
      expect_float_item(entry, m->u.config.value[i], entry->string, i);
      i++;
    }
    break;
  }
  case ASN_CMD_TORQUE:
  case ASN_CMD_VELOCITY: {
    const char *key = m->type == ASN_CMD_TORQUE ? "torque_nm" : "velocity_rad_s";
    expect_members(p, 1, key);
    expect_floats(p, key, m->u.cmd.value, m->u.cmd.n, 1);
    break;
  }
  case ASN_CMD_POSITION:
    expect_members(p, 2, "CMD_POSITION");
    expect_floats(p, "position_rad", m->u.position.position_rad, m->u.position.n, 1);
    expect_floats(p, "speed_rad_s", m->u.position.speed_rad_s, m->u.position.n, 1);
    break;
  case ASN_SAMPLE:
    expect_members(p, 5, "SAMPLE");
    expect_uint(p, "ack_seq", m->u.sample.ack_seq, 65535.0);
    expect_uint(p, "status", m->u.sample.status, 4294967295.0);
    expect_floats(p, "position_rad", m->u.sample.position_rad, m->u.sample.n, 1);
    expect_floats(p, "velocity_rad_s", m->u.sample.velocity_rad_s, m->u.sample.n, 1);
    expect_floats(p, "torque_nm", m->u.sample.torque_nm, m->u.sample.n, 1);
    break;
  case ASN_FAULT:
    expect_members(p, 3, "FAULT");
    expect_name(p, "code", m->u.fault.code, fault_names);
    expect_uint(p, "dof", m->u.fault.dof, 255.0);
    expect_text(p, "message", m->u.fault.message.p, m->u.fault.message.len);
    break;
  case ASN_ACK:
    expect_members(p, 4, "ACK");
    expect_uint(p, "seq", m->u.ack.seq, 65535.0);
    expect_name(p, "type", m->u.ack.type, type_names);
    expect_name(p, "status", m->u.ack.status, status_names);
    expect_text(p, "reason", m->u.ack.reason.p, m->u.ack.reason.len);
    break;
  case ASN_TRIAL: {
    const cJSON *begin = member(p, "begin");
    expect_members(p, 2, "TRIAL");
    if (begin != NULL && (!cJSON_IsBool(begin) || cJSON_IsTrue(begin) != (m->u.trial.begin == 1)))
      fail("begin: decoded %u, the JSON's differs", m->u.trial.begin);
    expect_floats(p, "target_rad", m->u.trial.target_rad, m->u.trial.n, 1);
    break;
  }
  case ASN_CURSOR: {
    const cJSON *rows = member(p, "rows");
    expect_members(p, 1, "CURSOR");
    if (rows == NULL) break;
    if (!cJSON_IsArray(rows) || cJSON_GetArraySize(rows) != m->u.cursor.n) {
      fail("rows: the JSON has %d, the decoded message %u", cJSON_GetArraySize(rows),
           m->u.cursor.n);
      break;
    }
    for (i = 0; i < m->u.cursor.n; i++) {
      const cJSON *row = cJSON_GetArrayItem(rows, i);
      if (!cJSON_IsArray(row) || cJSON_GetArraySize(row) != 4) {
        fail("rows[%d] is not four values", i);
        continue;
      }
      for (j = 0; j < 4; j++)
        expect_float_item(cJSON_GetArrayItem(row, j), m->u.cursor.rows[i][j], "rows", i * 4 + j);
    }
    break;
  }
  case ASN_PATIENT:
    expect_members(p, 1, "PATIENT");
    expect_text(p, "json", m->u.patient.json, m->u.patient.length);
    break;
  default: /* the empty payloads */
    expect_members(p, 0, "empty payload");
    break;
  }
}

/* ------------------------------------------------------------------ the vectors */

static uint8_t wire[WIRE_MAX], body[ASN_MAX_FRAME_BYTES], body2[ASN_MAX_FRAME_BYTES];
static uint8_t out[ASN_MAX_WIRE_BYTES], rx_buf[ASN_MAX_ENCODED_BYTES(ASN_MAX_FRAME_BYTES)];

/* The COBS block codes of an encoded frame end with a full block and an empty one (FF .. 01). */
static int ends_with_full_block(const uint8_t *w, size_t n) {
  size_t i = 0, prev = 0, last = 0;
  int blocks = 0;
  while (i < n) {
    prev = last;
    last = i;
    blocks++;
    if (w[i] == 0) return 0;
    i += w[i];
  }
  return blocks >= 2 && w[prev] == 0xFF && w[last] == 0x01 && last == n - 1;
}

static void check_valid(const cJSON *v) {
  const cJSON *hex = cJSON_GetObjectItemCaseSensitive(v, "hex");
  const cJSON *msg = cJSON_GetObjectItemCaseSensitive(v, "message");
  const cJSON *type;
  asn_message m, m2;
  asn_decode_result r;
  asn_rx rx;
  long n, want_type;
  uint64_t time_us;
  size_t k, len;
  int frames = 0;
  if (!cJSON_IsString(hex) || !cJSON_IsObject(msg)) {
    fail("a vector needs a hex string and a message object");
    return;
  }
  n = from_hex(hex->valuestring, wire, sizeof wire);
  if (n < 1 || wire[n - 1] != 0x00) {
    fail("the hex is not a frame ending in its 00 delimiter");
    return;
  }
  r = asn_decode(wire, (size_t)n - 1u, body, sizeof body, &m);
  if (r != ASN_DECODE_OK) {
    fail("asn_decode refused it (result %d)", (int)r);
    return;
  }
  type = member(msg, "type");
  want_type = cJSON_IsString(type) ? code_of(type_names, type->valuestring) : -1;
  if (want_type != (long)m.type) fail("type: decoded 0x%02x, the JSON's differs", m.type);
  expect_uint(msg, "seq", m.seq, 65535.0);
  if (!json_u64(member(msg, "time_us"), &time_us)) fail("time_us is not a u64");
  else if (time_us != m.time_us)
    fail("time_us: decoded %llu, the JSON says %llu", (unsigned long long)m.time_us,
         (unsigned long long)time_us);
  expect_members(msg, 4, "message");
  check_payload(member(msg, "payload"), &m);

  /* the decoded message encodes to the very same frame (sect. 9, item 2) */
  len = asn_encode(&m, body2, sizeof body2, out, sizeof out);
  if (len != (size_t)n || memcmp(out, wire, len) != 0)
    fail("asn_encode gives %zu bytes that differ from the %ld of the hex", len, n);

  /* the receiver takes it byte by byte as one frame */
  asn_rx_init(&rx, rx_buf, sizeof rx_buf);
  for (k = 0; k < (size_t)n; k++) {
    int got = asn_rx_push(&rx, wire[k]);
    if (got == 1) {
      frames++;
      if (rx.len != (size_t)n - 1u || memcmp(rx.buf, wire, rx.len) != 0)
        fail("asn_rx returned another run of bytes");
    } else if (got != 0) {
      fail("asn_rx counted a bad frame");
    }
  }
  if (frames != 1) fail("asn_rx returned %d frames, not 1", frames);

  /* a full block at the end: the form without the final 01 decodes too (sect. 2) */
  if (ends_with_full_block(wire, (size_t)n - 1u)) {
    r = asn_decode(wire, (size_t)n - 2u, body2, sizeof body2, &m2);
    if (r != ASN_DECODE_OK) fail("the form without the final 01 is refused (result %d)", (int)r);
    else if (asn_encode(&m2, body2, sizeof body2, out, sizeof out) != (size_t)n ||
             memcmp(out, wire, (size_t)n) != 0)
      fail("the form without the final 01 decodes to another message");
  }
}

/* The check of docs/protocol.md sect. 2 an invalid vector's reason names (the rest: check 6). */
static asn_decode_result expected_refusal(const char *reason) {
  static const struct {
    const char *phrase;
    asn_decode_result result;
  } table[] = {{"empty frame", ASN_DECODE_EMPTY},
               {"COBS", ASN_DECODE_COBS},
               {"shorter than header", ASN_DECODE_LENGTH},
               {"exceeds 1024", ASN_DECODE_LENGTH},
               {"longer than any valid frame", ASN_DECODE_LENGTH},
               {"CRC mismatch", ASN_DECODE_CRC},
               {"protocol version", ASN_DECODE_VERSION},
               {"unknown message type", ASN_DECODE_TYPE}};
  size_t i;
  for (i = 0; i < sizeof table / sizeof table[0]; i++)
    if (strncmp(reason, table[i].phrase, strlen(table[i].phrase)) == 0) return table[i].result;
  return ASN_DECODE_PAYLOAD;
}

static void check_invalid(const cJSON *v) {
  const cJSON *hex = cJSON_GetObjectItemCaseSensitive(v, "hex");
  const cJSON *reason = cJSON_GetObjectItemCaseSensitive(v, "reason");
  asn_decode_result r, want;
  asn_message m;
  asn_rx rx;
  long n;
  size_t k, frame_len, zeros = 0;
  if (!cJSON_IsString(hex) || !cJSON_IsString(reason)) {
    fail("an invalid vector needs a hex and a reason");
    return;
  }
  n = from_hex(hex->valuestring, wire, sizeof wire - 1u);
  if (n < 0) {
    fail("the hex is not hex");
    return;
  }
  for (k = 0; k < (size_t)n; k++) zeros += wire[k] == 0x00;
  /* the bytes before the frame's own delimiter, as Python's decode() takes them */
  frame_len = (n > 0 && wire[n - 1] == 0x00) ? (size_t)n - 1u : (size_t)n;
  r = asn_decode(wire, frame_len, body, sizeof body, &m);
  want = expected_refusal(reason->valuestring);
  if (r == ASN_DECODE_OK) fail("asn_decode accepted it");
  else if (r != want)
    fail("refused at check %d, the reason ('%s') names check %d", (int)r, reason->valuestring,
         (int)want);
  if ((r == ASN_DECODE_TYPE || r == ASN_DECODE_PAYLOAD) && m.type != body[1])
    fail("the header fields of an answerable frame are not set");

  /* As a stream (a delimiter added where there is none), no frame gets through the receiver.
   * A zero inside the hex (the doubled delimiter) makes two runs on a stream, the second empty:
   * there the run before it is a frame of its own (idle zeros, sect. 1), so that vector is a
   * decoder check only. */
  if (zeros > 1 || (zeros == 1 && wire[n - 1] != 0x00)) return;
  if (zeros == 0) wire[n++] = 0x00;
  asn_rx_init(&rx, rx_buf, sizeof rx_buf);
  for (k = 0; k < (size_t)n; k++) {
    int got = asn_rx_push(&rx, wire[k]);
    if (got == 1 && asn_decode(rx.buf, rx.len, body, sizeof body, &m) == ASN_DECODE_OK)
      fail("a frame got through the receiver");
  }
}

/* ------------------------------------------------------------------ COBS and CRC (sect. 2, 3) */

static void check_cobs_case(const uint8_t *data, size_t n, const uint8_t *enc, size_t e) {
  static uint8_t buf[600];
  size_t got = asn_cobs_encode(data, n, buf);
  long back;
  if (got != e || memcmp(buf, enc, e) != 0) fail("encodes %zu bytes to other bytes", n);
  if (got > ASN_MAX_ENCODED_BYTES(n)) fail("encoding exceeds ASN_MAX_ENCODED_BYTES");
  back = asn_cobs_decode(enc, e, buf);
  if (back != (long)n || memcmp(buf, data, n) != 0) fail("does not decode back to %zu bytes", n);
}

static void check_cobs(void) {
  static const uint8_t d1[] = {0x00}, e1[] = {0x01, 0x01};
  static const uint8_t d2[] = {0x00, 0x00}, e2[] = {0x01, 0x01, 0x01};
  static const uint8_t d3[] = {0x11, 0x22, 0x00, 0x33}, e3[] = {0x03, 0x11, 0x22, 0x02, 0x33};
  static const uint8_t d4[] = {0x11, 0x22, 0x33, 0x44}, e4[] = {0x05, 0x11, 0x22, 0x33, 0x44};
  static const uint8_t d5[] = {0x11, 0x00, 0x00, 0x00}, e5[] = {0x02, 0x11, 0x01, 0x01, 0x01};
  static const uint8_t bad[][4] = {{0x05, 0x11, 0x22, 0x33}, /* a block past the end */
                                   {0x02, 0x11, 0x00, 0x01}, /* a zero inside */
                                   {0x00, 0x01, 0x01, 0x01}}; /* a zero code */
  uint8_t d6[255], e6[257], tmp[300];
  size_t i;
  current = "COBS table of docs/protocol.md sect. 2";
  check_cobs_case(d1, sizeof d1, e1, sizeof e1);
  check_cobs_case(d2, sizeof d2, e2, sizeof e2);
  check_cobs_case(d3, sizeof d3, e3, sizeof e3);
  check_cobs_case(d4, sizeof d4, e4, sizeof e4);
  check_cobs_case(d5, sizeof d5, e5, sizeof e5);
  for (i = 0; i < 255; i++) d6[i] = (uint8_t)(i + 1); /* 01 02 .. FE FF */
  e6[0] = 0xFF;                                       /* 254 bytes: FF 01 .. FE 01 */
  memcpy(e6 + 1, d6, 254);
  e6[255] = 0x01;
  check_cobs_case(d6, 254, e6, 256);
  if (asn_cobs_decode(e6, 255, tmp) != 254 || memcmp(tmp, d6, 254) != 0)
    fail("FF 01 .. FE without the final 01 does not decode to the 254 bytes");
  e6[255] = 0x02; /* 255 bytes: FF 01 .. FE 02 FF */
  e6[256] = 0xFF;
  check_cobs_case(d6, 255, e6, 257);
  for (i = 0; i < sizeof bad / sizeof bad[0]; i++)
    if (asn_cobs_decode(bad[i], 4, tmp) != -1) fail("malformed COBS case %zu accepted", i);
  if (asn_cobs_decode(tmp, 0, tmp) != 0) fail("no bytes do not decode to no bytes");
}

static uint32_t rng_state = 0x12345678u;
static uint32_t rng(void) { /* xorshift32 */
  rng_state ^= rng_state << 13;
  rng_state ^= rng_state >> 17;
  rng_state ^= rng_state << 5;
  return rng_state;
}

/* The bitwise CRC of docs/protocol.md sect. 3, to check the table against. */
static uint32_t crc32_bitwise(const uint8_t *p, size_t n) {
  uint32_t crc = 0xFFFFFFFFu;
  int k;
  while (n--) {
    crc ^= *p++;
    for (k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
  }
  return crc ^ 0xFFFFFFFFu;
}

static void check_crc(void) {
  static const uint8_t check[] = "123456789";
  uint8_t data[1100];
  size_t i, trial;
  current = "CRC-32";
  if (asn_crc32(check, 9) != 0xCBF43926u)
    fail("CRC of '123456789' is 0x%08lx, not 0xCBF43926", (unsigned long)asn_crc32(check, 9));
  if (asn_crc32(check, 0) != 0u) fail("CRC of no bytes is not 0");
  for (i = 0; i < 256; i++) { /* every table entry */
    uint8_t b = (uint8_t)i;
    if (asn_crc32(&b, 1) != crc32_bitwise(&b, 1)) fail("table differs at byte 0x%02zx", i);
  }
  for (trial = 0; trial < 200; trial++) {
    size_t n = rng() % sizeof data;
    for (i = 0; i < n; i++) data[i] = (uint8_t)rng();
    if (asn_crc32(data, n) != crc32_bitwise(data, n)) fail("table CRC differs on %zu bytes", n);
  }
}

/* ------------------------------------------------------------------ text rules */

/* A second UTF-8 validator, written another way: decode the code point, then require the
 * shortest form, no surrogate and at most U+10FFFF. */
static int utf8_reference(const uint8_t *p, size_t n) {
  size_t i = 0;
  while (i < n) {
    uint32_t cp;
    size_t len, k;
    if (p[i] < 0x80) len = 1, cp = p[i];
    else if ((p[i] & 0xE0) == 0xC0) len = 2, cp = p[i] & 0x1Fu;
    else if ((p[i] & 0xF0) == 0xE0) len = 3, cp = p[i] & 0x0Fu;
    else if ((p[i] & 0xF8) == 0xF0) len = 4, cp = p[i] & 0x07u;
    else return 0;
    if (i + len > n) return 0;
    for (k = 1; k < len; k++) {
      if ((p[i + k] & 0xC0) != 0x80) return 0;
      cp = (cp << 6) | (p[i + k] & 0x3Fu);
    }
    if ((len == 2 && cp < 0x80) || (len == 3 && cp < 0x800) || (len == 4 && cp < 0x10000))
      return 0; /* overlong */
    if ((cp >= 0xD800 && cp <= 0xDFFF) || cp > 0x10FFFF) return 0;
    i += len;
  }
  return 1;
}

static void check_text(void) {
  static const struct {
    const char *bytes;
    int valid;
  } utf8[] = {{"", 1},
              {"caf\xc3\xa9", 1},
              {"\xe2\x82\xac", 1},
              {"\xf0\x9f\x98\x80", 1},
              {"\xf4\x8f\xbf\xbf", 1},       /* U+10FFFF */
              {"\xed\x9f\xbf", 1},           /* U+D7FF */
              {"\xee\x80\x80", 1},           /* U+E000 */
              {"\xc0\x80", 0},               /* overlong NUL */
              {"\xc1\xbf", 0},               /* overlong */
              {"\xe0\x80\x80", 0},           /* overlong */
              {"\xe0\x9f\xbf", 0},           /* overlong U+07FF */
              {"\xf0\x8f\xbf\xbf", 0},       /* overlong U+FFFF */
              {"\xed\xa0\x80", 0},           /* surrogate U+D800 */
              {"\xed\xbf\xbf", 0},           /* surrogate U+DFFF */
              {"\xf4\x90\x80\x80", 0},       /* U+110000 */
              {"\xf5\x80\x80\x80", 0},
              {"\xff", 0},
              {"\x80", 0},                   /* lone continuation */
              {"\xc3", 0},                   /* cut short */
              {"\xe2\x82", 0},
              {"\xe2\x28\xa1", 0}};
  static const struct {
    const char *text;
    int model, firmware;
  } ids[] = {{"elbow-exo", 1, 1},
             {"mahi-exo-ii_rev.C", 1, 1},
             {"fw-2.0.1+teensy41", 0, 1},
             {"0abc", 1, 1},
             {"", 0, 0},
             {"-exo", 0, 0},
             {".exo", 0, 0},
             {"+fw", 0, 0},
             {"elbow exo", 0, 0},
             {"abcdefghijklmnopqrstuvwxyz012345", 1, 1},  /* 32 characters */
             {"abcdefghijklmnopqrstuvwxyz0123456", 0, 0}, /* 33 */
             {"caf\xc3\xa9", 0, 0},
             {"a/b", 0, 0},
             {"a\nb", 0, 0}};
  uint8_t seq[4];
  uint32_t x;
  size_t i;
  current = "UTF-8 and identifier rules";
  for (i = 0; i < sizeof utf8 / sizeof utf8[0]; i++) {
    const uint8_t *b = (const uint8_t *)utf8[i].bytes;
    if (asn_is_utf8(b, strlen(utf8[i].bytes)) != utf8[i].valid) fail("UTF-8 case %zu", i);
  }
  if (asn_is_utf8((const uint8_t *)"a\0b", 3) != 1) fail("U+0000 is valid UTF-8");
  /* every sequence of up to three bytes, and a million of four, against the reference */
  for (x = 0; x < (1u << 24); x++) {
    seq[0] = (uint8_t)(x >> 16), seq[1] = (uint8_t)(x >> 8), seq[2] = (uint8_t)x;
    if (asn_is_utf8(seq, 3) != utf8_reference(seq, 3) ||
        (x < (1u << 16) && asn_is_utf8(seq + 1, 2) != utf8_reference(seq + 1, 2))) {
      fail("UTF-8 differs from the reference on %02x %02x %02x", seq[0], seq[1], seq[2]);
      break;
    }
  }
  for (i = 0; i < 1000000; i++) {
    x = rng();
    seq[0] = (uint8_t)(0xF0u | (x & 0x0Fu)); /* lead bytes F0 to FF */
    seq[1] = (uint8_t)(x >> 8), seq[2] = (uint8_t)(x >> 16), seq[3] = (uint8_t)(x >> 24);
    if (i % 2) seq[1] = (uint8_t)(0x80u | (seq[1] & 0x3Fu)); /* often well-formed */
    if (asn_is_utf8(seq, 4) != utf8_reference(seq, 4)) {
      fail("UTF-8 differs from the reference on %02x %02x %02x %02x", seq[0], seq[1], seq[2],
           seq[3]);
      break;
    }
  }
  for (i = 0; i < sizeof ids / sizeof ids[0]; i++) {
    const uint8_t *t = (const uint8_t *)ids[i].text;
    size_t n = strlen(ids[i].text);
    if (asn_is_model_identifier(t, n) != ids[i].model) fail("model identifier '%s'", ids[i].text);
    if (asn_is_firmware_version(t, n) != ids[i].firmware)
      fail("firmware version '%s'", ids[i].text);
  }
}

/* ------------------------------------------------------------------ the receiver (sect. 2) */

/* Push n bytes; count the frames that decode, and the over-long runs. */
static void push_all(asn_rx *rx, const uint8_t *p, size_t n, int *good, int *bad, int *overlong) {
  size_t k;
  asn_message m;
  for (k = 0; k < n; k++) {
    int got = asn_rx_push(rx, p[k]);
    if (got == 1) {
      if (asn_decode(rx->buf, rx->len, body, sizeof body, &m) == ASN_DECODE_OK) ++*good;
      else ++*bad;
    } else if (got == -1) {
      ++*overlong;
    }
  }
}

static void check_rx(const cJSON *vectors) {
  static const uint8_t delimiter[1] = {0x00};
  static uint8_t noise[2000];
  const cJSON *v;
  asn_rx rx;
  long n = 0;
  size_t i, trial;
  int good = 0, bad = 0, overlong = 0, frames = 0;
  current = "asn_rx resynchronization";
  /* the SAMPLE of the worked example (sect. 8) */
  cJSON_ArrayForEach(v, vectors) {
    const cJSON *hex = cJSON_GetObjectItemCaseSensitive(v, "hex");
    if (cJSON_IsString(hex) && strncmp(hex->valuestring, "0401202a0487d612", 16) == 0)
      n = from_hex(hex->valuestring, wire, sizeof wire);
  }
  if (n <= 0) {
    fail("the worked example's SAMPLE is not among the vectors");
    return;
  }
  asn_rx_init(&rx, rx_buf, sizeof rx_buf);
  for (trial = 0; trial < 300; trial++) {
    size_t len = 1 + rng() % 200; /* noise of non-zero bytes */
    for (i = 0; i < len; i++) noise[i] = (uint8_t)(1u + rng() % 255u);
    if (trial % 3 == 0 && len >= 2) noise[rng() % (len - 1)] = 0x00; /* cut by a zero */
    push_all(&rx, noise, len, &good, &bad, &overlong);
    if (trial % 2 == 0) { /* a delimiter ends the noise: the next frame gets through */
      push_all(&rx, delimiter, 1, &good, &bad, &overlong);
      frames++;
    }
    /* otherwise the noise merges with the frame and that frame is lost */
    push_all(&rx, wire, (size_t)n, &good, &bad, &overlong);
  }
  if (good != frames) fail("%d frames got through, %d should", good, frames);
  if (overlong != 0) fail("%d runs counted over-long", overlong);
  if (bad < 300) fail("only %d bad frames from 300 noise bursts", bad);
  /* a clean frame after all that */
  good = 0;
  push_all(&rx, wire, (size_t)n, &good, &bad, &overlong);
  if (good != 1) fail("a clean frame after the noise is not taken");

  current = "asn_rx over-long run";
  asn_rx_init(&rx, rx_buf, 64);
  for (i = 0; i < 64; i++) noise[i] = 0x11;
  good = bad = overlong = 0;
  push_all(&rx, noise, 64, &good, &bad, &overlong); /* exactly cap bytes: a frame */
  if (asn_rx_push(&rx, 0x00) != 1 || rx.len != 64) fail("a run of exactly cap bytes is refused");
  for (i = 0; i < 1100; i++) noise[i] = (uint8_t)(1u + i % 255u);
  push_all(&rx, noise, 65, &good, &bad, &overlong); /* cap + 1 bytes */
  if (asn_rx_push(&rx, 0x00) != -1) fail("a run of cap + 1 bytes is not counted -1");
  push_all(&rx, noise, 1000, &good, &bad, &overlong);
  if (asn_rx_push(&rx, 0x00) != -1) fail("a run of 1000 bytes is not counted -1");
  if (asn_rx_push(&rx, 0x00) != 0) fail("an idle delimiter after an over-long run is counted");
  if (overlong != 0 || good != 0 || bad != 0) fail("over-long bytes returned a frame");
  asn_rx_init(&rx, rx_buf, sizeof rx_buf);
  push_all(&rx, noise, 1100, &good, &bad, &overlong);
  push_all(&rx, delimiter, 1, &good, &bad, &overlong);
  push_all(&rx, wire, (size_t)n, &good, &bad, &overlong);
  if (overlong != 1 || good != 1 || bad != 0)
    fail("1100 bytes then a frame: %d over-long, %d good, %d bad (want 1, 1, 0)", overlong, good,
         bad);
}

/* ------------------------------------------------------------------ the encoder's rules */

static asn_str str_of(const char *s) {
  asn_str t;
  t.p = (const uint8_t *)s;
  t.len = (uint8_t)strlen(s);
  return t;
}

static size_t encode_msg(const asn_message *m) {
  return asn_encode(m, body, sizeof body, out, sizeof out);
}

static void check_encoder(void) {
  static uint8_t json[1010];
  asn_message m, d;
  size_t len, i;
  current = "asn_encode rules";
  memset(&m, 0, sizeof m);
  m.type = ASN_HELLO;
  m.u.hello.name = str_of("elbow-exo");
  m.u.hello.firmware = str_of("1.0.0");
  m.u.hello.n = 1;
  m.u.hello.dofs[0].name = str_of("elbow");
  if (encode_msg(&m) == 0) fail("a valid HELLO is refused");
  m.u.hello.n = 0;
  if (encode_msg(&m) != 0) fail("a HELLO with no DOF is encoded");
  m.u.hello.n = 17;
  if (encode_msg(&m) != 0) fail("a HELLO with 17 DOFs is encoded");
  m.u.hello.n = 1;
  m.u.hello.name = str_of("John Smith");
  if (encode_msg(&m) != 0) fail("a HELLO with free text as its name is encoded");
  m.u.hello.name = str_of("elbow-exo");
  m.u.hello.firmware = str_of("1.0 beta");
  if (encode_msg(&m) != 0) fail("a HELLO with a space in its firmware is encoded");
  m.u.hello.firmware = str_of("1.0.0");
  m.u.hello.dofs[0].name = str_of("");
  if (encode_msg(&m) != 0) fail("a HELLO with an empty DOF name is encoded");

  memset(&m, 0, sizeof m);
  m.type = ASN_CONFIG_SET;
  m.u.config.k = 2;
  m.u.config.key[0] = ASN_KEY_STREAM;
  m.u.config.key[1] = ASN_KEY_STREAM;
  if (encode_msg(&m) != 0) fail("a CONFIG_SET with a key twice is encoded");
  m.u.config.key[1] = 9;
  if (encode_msg(&m) != 0) fail("a CONFIG_SET with key 9 is encoded");
  m.u.config.key[1] = ASN_KEY_SAMPLE_RATE_HZ;
  if (encode_msg(&m) == 0) fail("a valid CONFIG_SET is refused");
  m.u.config.k = 5;
  if (encode_msg(&m) != 0) fail("a CONFIG_SET with 5 entries is encoded");

  memset(&m, 0, sizeof m);
  m.type = ASN_FAULT;
  m.u.fault.code = 7;
  if (encode_msg(&m) != 0) fail("a FAULT with code 7 is encoded");
  m.u.fault.code = 6;
  m.u.fault.message = str_of("\xed\xa0\x80");
  if (encode_msg(&m) != 0) fail("a FAULT with a surrogate in its message is encoded");

  memset(&m, 0, sizeof m);
  m.type = ASN_ACK;
  m.u.ack.status = 4;
  if (encode_msg(&m) != 0) fail("an ACK with status 4 is encoded");
  /* a device answers a type code it does not know with that code (sect. 5): the encoder takes
   * any code, and the decoder, like Python's, refuses an ACK of an unknown type */
  m.u.ack.status = ASN_ACK_UNSUPPORTED;
  m.u.ack.type = 0x7F;
  len = encode_msg(&m);
  if (len == 0) fail("an ACK UNSUPPORTED of type code 0x7f is refused");
  else if (asn_decode(out, len - 1u, body2, sizeof body2, &d) != ASN_DECODE_PAYLOAD)
    fail("an ACK of unknown type 0x7f is not refused as a payload error");

  memset(&m, 0, sizeof m);
  m.type = ASN_TRIAL;
  m.u.trial.begin = 2;
  if (encode_msg(&m) != 0) fail("a TRIAL with begin 2 is encoded");
  m.type = ASN_CMD_TORQUE;
  m.u.cmd.n = 17;
  if (encode_msg(&m) != 0) fail("a CMD_TORQUE with 17 DOFs is encoded");
  m.type = 0x7F;
  if (encode_msg(&m) != 0) fail("an unknown type 0x7f is encoded");

  memset(&m, 0, sizeof m);
  m.type = ASN_PATIENT;
  memset(json, 'x', sizeof json);
  m.u.patient.json = json;
  m.u.patient.length = ASN_MAX_PATIENT_JSON;
  len = encode_msg(&m); /* a body of the full 1024 bytes */
  if (len == 0 || len > ASN_MAX_WIRE_BYTES) fail("the longest PATIENT takes %zu bytes", len);
  else if (asn_decode(out, len - 1u, body2, sizeof body2, &d) != ASN_DECODE_OK ||
           d.u.patient.length != ASN_MAX_PATIENT_JSON || memcmp(d.u.patient.json, json, 1006) != 0)
    fail("the longest PATIENT does not decode back");
  if (asn_encode(&m, body, sizeof body, out, len - 1u) != 0) fail("out_cap one byte short taken");
  if (asn_encode(&m, body, sizeof body - 1u, out, sizeof out) != 0)
    fail("body_cap one byte short taken");
  m.u.patient.length = ASN_MAX_PATIENT_JSON + 1;
  if (encode_msg(&m) != 0) fail("a PATIENT of 1007 bytes is encoded");
  m.u.patient.length = 3;
  json[1] = 0xC0;
  if (encode_msg(&m) != 0) fail("a PATIENT that is not UTF-8 is encoded");

  /* a receiver with a small body buffer refuses longer frames at the length check */
  memset(&m, 0, sizeof m);
  m.type = ASN_CMD_TORQUE;
  m.u.cmd.n = 4;
  for (i = 0; i < 4; i++) m.u.cmd.value[i] = 1.0f;
  len = encode_msg(&m); /* a body of 17 + 16 = 33 bytes */
  if (asn_decode(out, len - 1u, body2, 33, &d) != ASN_DECODE_OK) fail("a 33-byte body in 33");
  if (asn_decode(out, len - 1u, body2, 32, &d) != ASN_DECODE_LENGTH) fail("a 33-byte body in 32");
}

/* ------------------------------------------------------------------ the decoder's rules */

/* The frame of a body built here (header, payload, the bitwise CRC) decoded; the result. */
static asn_decode_result decode_built(uint8_t type, const uint8_t *payload, size_t n,
                                      asn_message *m) {
  static uint8_t b[ASN_MAX_FRAME_BYTES + 64], w[ASN_MAX_WIRE_BYTES + 64];
  uint32_t crc;
  size_t len, k;
  memset(b, 0, ASN_HEADER_BYTES);
  b[0] = 1;
  b[1] = type;
  b[2] = 0x34, b[3] = 0x12; /* seq 0x1234 */
  memcpy(b + ASN_HEADER_BYTES, payload, n);
  crc = crc32_bitwise(b, ASN_HEADER_BYTES + n);
  for (k = 0; k < 4; k++) b[ASN_HEADER_BYTES + n + k] = (uint8_t)(crc >> (8 * k));
  len = asn_cobs_encode(b, ASN_HEADER_BYTES + n + 4, w);
  return asn_decode(w, len, body, sizeof body, m);
}

static void check_decoder(void) {
  /* HELLO: rate 100, timeout 250, masks 1 and 1, name "exo", firmware "1.0", then n */
  static const uint8_t hello0[] = {100, 0, 250, 0, 1, 1, 3, 'e', 'x', 'o', 3, '1', '.', '0', 0};
  static const uint8_t hello1[] = {100, 0, 250, 0, 1, 1, 3, 'e', 'x', 'o', 3, '1', '.', '0', 1,
                                   1, 'a', 0, 0, 0x80, 0x3F, 0, 0, 0, 0, 0, 0, 0x80, 0x3F,
                                   0x10, 0x27, 0, 0};
  static const uint8_t config_key0[] = {1, 0, 0, 0, 0x80, 0x3F};
  static const uint8_t fault_code0[] = {0, 255, 0};
  static const uint8_t trial_end[] = {0, 0}, trial_begin[] = {1, 1, 0, 0, 0x80, 0x3F};
  static const uint8_t patient_empty[] = {0, 0}, patient_surrogate[] = {3, 0, 0xED, 0xA0, 0x80};
  static const uint8_t torque0[] = {0};
  uint8_t buf[ASN_MAX_PAYLOAD_BYTES], st;
  asn_message m;
  asn_decode_result r;
  current = "asn_decode rules";
  if (decode_built(ASN_HELLO, hello0, sizeof hello0, &m) != ASN_DECODE_PAYLOAD)
    fail("a HELLO with sound strings and no DOF is accepted");
  if ((r = decode_built(ASN_HELLO, hello1, sizeof hello1, &m)) != ASN_DECODE_OK)
    fail("a sound one-DOF HELLO is refused (%d)", (int)r);
  else if (m.seq != 0x1234 || m.u.hello.n != 1 ||
           m.u.hello.dofs[0].encoder_counts_per_rev != 10000 ||
           m.u.hello.dofs[0].torque_limit_nm != 1.0f || m.u.hello.dofs[0].position_max_rad != 1.0f)
    fail("the one-DOF HELLO decodes to other values");
  memcpy(buf, hello1, sizeof hello1);
  buf[14] = 17; /* 17 DOFs announced */
  if (decode_built(ASN_HELLO, buf, sizeof hello1, &m) != ASN_DECODE_PAYLOAD)
    fail("a HELLO of 17 DOFs is accepted");
  if (decode_built(ASN_CONFIG, config_key0, sizeof config_key0, &m) != ASN_DECODE_PAYLOAD)
    fail("a CONFIG with key 0 is accepted");
  if (decode_built(ASN_FAULT, fault_code0, sizeof fault_code0, &m) != ASN_DECODE_PAYLOAD)
    fail("a FAULT with code 0 is accepted");
  if (decode_built(ASN_TRIAL, trial_end, sizeof trial_end, &m) != ASN_DECODE_OK ||
      m.u.trial.begin != 0 || m.u.trial.n != 0)
    fail("a TRIAL end is refused");
  if (decode_built(ASN_TRIAL, trial_begin, sizeof trial_begin, &m) != ASN_DECODE_OK ||
      m.u.trial.begin != 1 || m.u.trial.n != 1 || m.u.trial.target_rad[0] != 1.0f)
    fail("a TRIAL begin is refused");
  if (decode_built(ASN_PATIENT, patient_empty, sizeof patient_empty, &m) != ASN_DECODE_OK ||
      m.u.patient.length != 0)
    fail("an empty PATIENT is refused");
  if (decode_built(ASN_PATIENT, patient_surrogate, sizeof patient_surrogate, &m) !=
      ASN_DECODE_PAYLOAD)
    fail("a PATIENT holding a surrogate is accepted");
  if (decode_built(ASN_CMD_TORQUE, torque0, sizeof torque0, &m) != ASN_DECODE_OK || m.u.cmd.n != 0)
    fail("a CMD_TORQUE of no DOF is refused (it is well-formed; the device answers BAD_VALUE)");
  memset(buf, 0, sizeof buf);
  buf[0] = 17; /* CURSOR, SAMPLE: 17 DOFs with every byte present */
  if (decode_built(ASN_CURSOR, buf, 1 + 17 * 16, &m) != ASN_DECODE_PAYLOAD)
    fail("a CURSOR of 17 DOFs is accepted");
  buf[0] = 16;
  if (decode_built(ASN_CURSOR, buf, 1 + 16 * 16, &m) != ASN_DECODE_OK || m.u.cursor.n != 16)
    fail("a CURSOR of 16 DOFs is refused");
  buf[0] = 0, buf[6] = 17;
  if (decode_built(ASN_SAMPLE, buf, 7 + 17 * 12, &m) != ASN_DECODE_PAYLOAD)
    fail("a SAMPLE of 17 DOFs is accepted");
  buf[6] = 0;
  for (st = 0; st < 5; st++) { /* ACK: seq, type CMD_RESET, status, empty reason */
    uint8_t ack[5] = {1, 0, ASN_CMD_RESET, 0, 0};
    ack[3] = st;
    r = decode_built(ASN_ACK, ack, sizeof ack, &m);
    if ((st <= ASN_ACK_UNSUPPORTED) != (r == ASN_DECODE_OK))
      fail("ACK status %u: result %d", st, (int)r);
  }
  if (decode_built(0x7F, buf, 0, &m) != ASN_DECODE_TYPE || m.type != 0x7F || m.seq != 0x1234)
    fail("an unknown type does not leave its header fields set");
}

/* ------------------------------------------------------------------ main */

static char *read_file(const char *path, size_t *n) {
  FILE *f = fopen(path, "rb");
  char *buf;
  long size;
  if (f == NULL) return NULL;
  if (fseek(f, 0, SEEK_END) != 0 || (size = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
    fclose(f);
    return NULL;
  }
  buf = malloc((size_t)size + 1u);
  if (buf != NULL && fread(buf, 1, (size_t)size, f) != (size_t)size) {
    free(buf);
    buf = NULL;
  }
  fclose(f);
  if (buf != NULL) buf[size] = '\0';
  *n = (size_t)size;
  return buf;
}

int main(int argc, char **argv) {
  char *text, *quoted;
  size_t n;
  cJSON *root;
  const cJSON *vectors, *invalid, *v;
  int n_valid = 0, n_invalid = 0;
  if (argc != 2) {
    fprintf(stderr, "usage: %s tests/data/protocol_vectors.json\n", argv[0]);
    return 2;
  }
  text = read_file(argv[1], &n);
  if (text == NULL) {
    fprintf(stderr, "cannot read %s\n", argv[1]);
    return 2;
  }
  quoted = quote_long_integers(text, n);
  root = quoted ? cJSON_Parse(quoted) : NULL;
  free(text);
  free(quoted);
  vectors = cJSON_GetObjectItemCaseSensitive(root, "vectors");
  invalid = cJSON_GetObjectItemCaseSensitive(root, "invalid");
  if (!cJSON_IsArray(vectors) || !cJSON_IsArray(invalid)) {
    fprintf(stderr, "%s: not a vectors file (no 'vectors' and 'invalid' arrays)\n", argv[1]);
    cJSON_Delete(root);
    return 2;
  }
  cJSON_ArrayForEach(v, vectors) {
    const cJSON *name = cJSON_GetObjectItemCaseSensitive(v, "name");
    current = cJSON_IsString(name) ? name->valuestring : "(a vector without a name)";
    check_valid(v);
    n_valid++;
  }
  cJSON_ArrayForEach(v, invalid) {
    const cJSON *name = cJSON_GetObjectItemCaseSensitive(v, "name");
    current = cJSON_IsString(name) ? name->valuestring : "(an invalid vector without a name)";
    check_invalid(v);
    n_invalid++;
  }
  check_cobs();
  check_crc();
  check_text();
  check_rx(vectors);
  check_encoder();
  check_decoder();
  cJSON_Delete(root);
  if (failures > 0) {
    printf("protocol vectors: %d valid, %d invalid, %d failure(s)\n", n_valid, n_invalid, failures);
    return 1;
  }
  printf("protocol vectors: %d valid, %d invalid, all passed\n", n_valid, n_invalid);
  return 0;
}
