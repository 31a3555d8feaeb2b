/* The asneeded wire protocol, version 1 (docs/protocol.md): COBS framing, CRC-32, the 12-byte
 * header and every message type, in portable C99.
 *
 * No dynamic allocation and no floating-point arithmetic: a float field travels as its four
 * bytes (memcpy), so the codec runs on boards without an FPU. A decoded message's strings
 * point into the body buffer the caller gave asn_decode(), and stay valid while it does.
 */
#ifndef ASN_PROTOCOL_H
#define ASN_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#define ASN_PROTOCOL_VERSION 1
#define ASN_HEADER_BYTES 12
#define ASN_CRC_BYTES 4
#define ASN_MIN_BODY_BYTES 16    /* header + CRC */
#define ASN_MAX_FRAME_BYTES 1024 /* the longest body */
#define ASN_MAX_PAYLOAD_BYTES (ASN_MAX_FRAME_BYTES - ASN_MIN_BODY_BYTES)
/* the longest encoded body (COBS adds one byte per 254, plus one), without the delimiter */
#define ASN_MAX_ENCODED_BYTES(body) ((body) + (body) / 254u + 1u)
#define ASN_MAX_WIRE_BYTES (ASN_MAX_ENCODED_BYTES(ASN_MAX_FRAME_BYTES) + 1u)
#define ASN_PROTOCOL_MAX_DOFS 16 /* the protocol's limit */
#ifndef ASN_MAX_DOFS
#define ASN_MAX_DOFS 16 /* this build's limit (a small board may lower it; <= 16) */
#endif
#define ASN_MAX_CONFIG_ENTRIES 4
#define ASN_MAX_PATIENT_JSON 1006

enum asn_type {
  ASN_HELLO = 0x01,
  ASN_HELLO_REQUEST = 0x02,
  ASN_CONFIG_SET = 0x03,
  ASN_CONFIG_GET = 0x04,
  ASN_CONFIG = 0x05,
  ASN_CMD_TORQUE = 0x10,
  ASN_CMD_POSITION = 0x11,
  ASN_CMD_VELOCITY = 0x12,
  ASN_CMD_STOP = 0x13,
  ASN_CMD_RESET = 0x14,
  ASN_SAMPLE = 0x20,
  ASN_HEARTBEAT = 0x21,
  ASN_FAULT = 0x30,
  ASN_ACK = 0x40,
  ASN_TRIAL = 0x50,
  ASN_CURSOR = 0x51,
  ASN_PATIENT = 0x52
};

enum asn_config_key {
  ASN_KEY_SAMPLE_RATE_HZ = 1,
  ASN_KEY_HOST_TIMEOUT_S = 2,
  ASN_KEY_TORQUE_LIMIT_NM = 3,
  ASN_KEY_STREAM = 4
};

enum asn_ack_status { ASN_ACK_OK = 0, ASN_ACK_REFUSED = 1, ASN_ACK_BAD_VALUE = 2, ASN_ACK_UNSUPPORTED = 3 };

/* HELLO's masks and SAMPLE's status bits */
#define ASN_SENSOR_POSITION 0x01u
#define ASN_SENSOR_VELOCITY 0x02u
#define ASN_SENSOR_TORQUE 0x04u
#define ASN_SENSOR_FSR 0x08u
#define ASN_SENSOR_EMG 0x10u
#define ASN_COMMAND_TORQUE 0x01u
#define ASN_COMMAND_POSITION 0x02u
#define ASN_COMMAND_VELOCITY 0x04u
#define ASN_STATUS_HOST_TIMEOUT 0x01u
#define ASN_STATUS_DEVICE_FAULT 0x02u
#define ASN_STATUS_STREAMING 0x04u
#define ASN_STATUS_MOTORS_ENABLED 0x08u

/* A string on the wire: len bytes of UTF-8 at p (not NUL-terminated). */
typedef struct {
  const uint8_t *p;
  uint8_t len;
} asn_str;

typedef struct {
  asn_str name;
  float torque_limit_nm;
  float position_min_rad;
  float position_max_rad;
  uint32_t encoder_counts_per_rev;
} asn_hello_dof;

typedef struct {
  uint8_t type; /* enum asn_type */
  uint16_t seq;
  uint64_t time_us;
  union {
    struct {
      uint16_t rate_hz, host_timeout_ms;
      uint8_t sensors, commands;
      asn_str name, firmware;
      uint8_t n;
      asn_hello_dof dofs[ASN_MAX_DOFS];
    } hello;
    struct { /* CONFIG_SET and CONFIG */
      uint8_t k;
      uint8_t key[ASN_MAX_CONFIG_ENTRIES];
      float value[ASN_MAX_CONFIG_ENTRIES];
    } config;
    struct { /* CMD_TORQUE (N·m) and CMD_VELOCITY (rad/s) */
      uint8_t n;
      float value[ASN_MAX_DOFS];
    } cmd;
    struct { /* CMD_POSITION */
      uint8_t n;
      float position_rad[ASN_MAX_DOFS];
      float speed_rad_s[ASN_MAX_DOFS];
    } position;
    struct {
      uint16_t ack_seq;
      uint32_t status;
      uint8_t n;
      float position_rad[ASN_MAX_DOFS];
      float velocity_rad_s[ASN_MAX_DOFS];
      float torque_nm[ASN_MAX_DOFS];
    } sample;
    struct {
      uint8_t code; /* enum asn_wire_fault (asn_causes.h) */
      uint8_t dof;  /* 255: no single DOF */
      asn_str message;
    } fault;
    struct {
      uint16_t seq;
      uint8_t type;   /* the type code answered */
      uint8_t status; /* enum asn_ack_status */
      asn_str reason;
    } ack;
    struct {
      uint8_t begin; /* 0 or 1 */
      uint8_t n;
      float target_rad[ASN_MAX_DOFS];
    } trial;
    struct {
      uint8_t n;
      float rows[ASN_MAX_DOFS][4]; /* position rad, velocity rad/s, acceleration rad/s², mode */
    } cursor;
    struct {
      uint16_t length;
      const uint8_t *json;
    } patient;
  } u;
} asn_message;

/* Why asn_decode() refused a frame, in the order of the checks (docs/protocol.md, sect. 2). */
typedef enum {
  ASN_DECODE_OK = 0,
  ASN_DECODE_EMPTY = 1,   /* nothing between the delimiters */
  ASN_DECODE_COBS = 2,    /* not valid COBS */
  ASN_DECODE_LENGTH = 3,  /* body shorter than 16 or longer than 1024 bytes (or than body_cap) */
  ASN_DECODE_CRC = 4,     /* CRC mismatch */
  ASN_DECODE_VERSION = 5, /* another protocol version */
  ASN_DECODE_TYPE = 6,    /* unknown message type (the header is sound: a device answers UNSUPPORTED) */
  ASN_DECODE_PAYLOAD = 7  /* the payload does not have its type's layout (a device answers BAD_VALUE) */
} asn_decode_result;

/* COBS-encode n bytes of in into out (room for ASN_MAX_ENCODED_BYTES(n)); returns the encoded
 * length, without the delimiter. */
size_t asn_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);
/* COBS-decode the n bytes between two delimiters into out (room for n bytes); returns the
 * decoded length, or -1 if they are not valid COBS. */
long asn_cobs_decode(const uint8_t *in, size_t n, uint8_t *out);
/* CRC-32 of IEEE 802.3 (zlib's crc32): asn_crc32("123456789", 9) == 0xCBF43926. */
uint32_t asn_crc32(const uint8_t *p, size_t n);

/* Decode one frame: the n bytes between two delimiters (neither included). body is the
 * caller's scratch of body_cap bytes (ASN_MAX_FRAME_BYTES takes every frame; a small board may
 * give less and refuses longer frames with ASN_DECODE_LENGTH). On ASN_DECODE_TYPE and
 * ASN_DECODE_PAYLOAD the header fields (type, seq, time_us) of msg are set, so that the frame
 * can be answered. A count above ASN_MAX_DOFS is ASN_DECODE_PAYLOAD. */
asn_decode_result asn_decode(const uint8_t *wire, size_t n, uint8_t *body, size_t body_cap,
                             asn_message *msg);

/* Encode msg into out: COBS(body) and the 0x00 delimiter, body built in the caller's scratch
 * body (body_cap bytes). Returns the bytes written to out, or 0 if msg breaks its type's rules
 * (a count over its limit, a HELLO string that is not an identifier, bad UTF-8, an unknown
 * enum value) or does not fit in body_cap or out_cap. */
size_t asn_encode(const asn_message *msg, uint8_t *body, size_t body_cap, uint8_t *out,
                  size_t out_cap);

/* The receiver of docs/protocol.md sect. 2: bytes in, one frame at each delimiter. */
typedef struct {
  uint8_t *buf;
  size_t cap, len;
  uint8_t skip; /* an over-long run: discard up to the next 0x00 */
  uint8_t held; /* buf holds the frame the last push returned; the next push clears it */
} asn_rx;

void asn_rx_init(asn_rx *rx, uint8_t *buf, size_t cap);
/* Feed one byte. Returns 1 when a delimiter ends a non-empty frame (its rx->len bytes are in
 * rx->buf until the next call), -1 when it ends a run longer than cap (one bad frame), else 0. */
int asn_rx_push(asn_rx *rx, uint8_t byte);

/* Text checks of HELLO (docs/protocol.md, HELLO): 1 if valid. */
int asn_is_model_identifier(const uint8_t *p, size_t n);
int asn_is_firmware_version(const uint8_t *p, size_t n);
int asn_is_utf8(const uint8_t *p, size_t n);

#endif
