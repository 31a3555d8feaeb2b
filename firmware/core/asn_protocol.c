/* The asneeded wire protocol, version 1: the codec of asn_protocol.h (docs/protocol.md).
 *
 * Portable C99: no dynamic allocation, no floating-point arithmetic (a float field is the four
 * bytes of its IEEE 754 binary32, moved with memcpy through a uint32_t), and every integer is
 * assembled byte by byte, so the code is right on a little- or big-endian machine and never
 * dereferences an unaligned pointer.
 *
 * CRC-32: a 256-entry table (1 KiB, const). On AVR it is placed in flash (PROGMEM) and read
 * with pgm_read_dword, so it costs no RAM; everywhere else const puts it in .rodata (flash on a
 * Cortex-M). The table is the reflected polynomial 0xEDB88320 applied to each byte value
 * (docs/protocol.md sect. 3, CRC-32); the C tests check it against the bitwise loop.
 */
#include "asn_protocol.h"

#include <string.h>

#ifdef __AVR__
#include <avr/pgmspace.h>
#define ASN_CRC_STORAGE PROGMEM
#define ASN_CRC_ENTRY(i) pgm_read_dword(&crc_table[(i)])
#else
#define ASN_CRC_STORAGE
#define ASN_CRC_ENTRY(i) crc_table[(i)]
#endif

/* crc_table[b]: eight reflected shift-and-XOR steps (polynomial 0xEDB88320) applied to b. */
static const uint32_t crc_table[256] ASN_CRC_STORAGE = {
    0x00000000u, 0x77073096u, 0xEE0E612Cu, 0x990951BAu, 0x076DC419u, 0x706AF48Fu,
    0xE963A535u, 0x9E6495A3u, 0x0EDB8832u, 0x79DCB8A4u, 0xE0D5E91Eu, 0x97D2D988u,
    0x09B64C2Bu, 0x7EB17CBDu, 0xE7B82D07u, 0x90BF1D91u, 0x1DB71064u, 0x6AB020F2u,
    0xF3B97148u, 0x84BE41DEu, 0x1ADAD47Du, 0x6DDDE4EBu, 0xF4D4B551u, 0x83D385C7u,
    0x136C9856u, 0x646BA8C0u, 0xFD62F97Au, 0x8A65C9ECu, 0x14015C4Fu, 0x63066CD9u,
    0xFA0F3D63u, 0x8D080DF5u, 0x3B6E20C8u, 0x4C69105Eu, 0xD56041E4u, 0xA2677172u,
    0x3C03E4D1u, 0x4B04D447u, 0xD20D85FDu, 0xA50AB56Bu, 0x35B5A8FAu, 0x42B2986Cu,
    0xDBBBC9D6u, 0xACBCF940u, 0x32D86CE3u, 0x45DF5C75u, 0xDCD60DCFu, 0xABD13D59u,
    0x26D930ACu, 0x51DE003Au, 0xC8D75180u, 0xBFD06116u, 0x21B4F4B5u, 0x56B3C423u,
    0xCFBA9599u, 0xB8BDA50Fu, 0x2802B89Eu, 0x5F058808u, 0xC60CD9B2u, 0xB10BE924u,
    0x2F6F7C87u, 0x58684C11u, 0xC1611DABu, 0xB6662D3Du, 0x76DC4190u, 0x01DB7106u,
    0x98D220BCu, 0xEFD5102Au, 0x71B18589u, 0x06B6B51Fu, 0x9FBFE4A5u, 0xE8B8D433u,
    0x7807C9A2u, 0x0F00F934u, 0x9609A88Eu, 0xE10E9818u, 0x7F6A0DBBu, 0x086D3D2Du,
    0x91646C97u, 0xE6635C01u, 0x6B6B51F4u, 0x1C6C6162u, 0x856530D8u, 0xF262004Eu,
    0x6C0695EDu, 0x1B01A57Bu, 0x8208F4C1u, 0xF50FC457u, 0x65B0D9C6u, 0x12B7E950u,
    0x8BBEB8EAu, 0xFCB9887Cu, 0x62DD1DDFu, 0x15DA2D49u, 0x8CD37CF3u, 0xFBD44C65u,
    0x4DB26158u, 0x3AB551CEu, 0xA3BC0074u, 0xD4BB30E2u, 0x4ADFA541u, 0x3DD895D7u,
    0xA4D1C46Du, 0xD3D6F4FBu, 0x4369E96Au, 0x346ED9FCu, 0xAD678846u, 0xDA60B8D0u,
    0x44042D73u, 0x33031DE5u, 0xAA0A4C5Fu, 0xDD0D7CC9u, 0x5005713Cu, 0x270241AAu,
    0xBE0B1010u, 0xC90C2086u, 0x5768B525u, 0x206F85B3u, 0xB966D409u, 0xCE61E49Fu,
    0x5EDEF90Eu, 0x29D9C998u, 0xB0D09822u, 0xC7D7A8B4u, 0x59B33D17u, 0x2EB40D81u,
    0xB7BD5C3Bu, 0xC0BA6CADu, 0xEDB88320u, 0x9ABFB3B6u, 0x03B6E20Cu, 0x74B1D29Au,
    0xEAD54739u, 0x9DD277AFu, 0x04DB2615u, 0x73DC1683u, 0xE3630B12u, 0x94643B84u,
    0x0D6D6A3Eu, 0x7A6A5AA8u, 0xE40ECF0Bu, 0x9309FF9Du, 0x0A00AE27u, 0x7D079EB1u,
    0xF00F9344u, 0x8708A3D2u, 0x1E01F268u, 0x6906C2FEu, 0xF762575Du, 0x806567CBu,
    0x196C3671u, 0x6E6B06E7u, 0xFED41B76u, 0x89D32BE0u, 0x10DA7A5Au, 0x67DD4ACCu,
    0xF9B9DF6Fu, 0x8EBEEFF9u, 0x17B7BE43u, 0x60B08ED5u, 0xD6D6A3E8u, 0xA1D1937Eu,
    0x38D8C2C4u, 0x4FDFF252u, 0xD1BB67F1u, 0xA6BC5767u, 0x3FB506DDu, 0x48B2364Bu,
    0xD80D2BDAu, 0xAF0A1B4Cu, 0x36034AF6u, 0x41047A60u, 0xDF60EFC3u, 0xA867DF55u,
    0x316E8EEFu, 0x4669BE79u, 0xCB61B38Cu, 0xBC66831Au, 0x256FD2A0u, 0x5268E236u,
    0xCC0C7795u, 0xBB0B4703u, 0x220216B9u, 0x5505262Fu, 0xC5BA3BBEu, 0xB2BD0B28u,
    0x2BB45A92u, 0x5CB36A04u, 0xC2D7FFA7u, 0xB5D0CF31u, 0x2CD99E8Bu, 0x5BDEAE1Du,
    0x9B64C2B0u, 0xEC63F226u, 0x756AA39Cu, 0x026D930Au, 0x9C0906A9u, 0xEB0E363Fu,
    0x72076785u, 0x05005713u, 0x95BF4A82u, 0xE2B87A14u, 0x7BB12BAEu, 0x0CB61B38u,
    0x92D28E9Bu, 0xE5D5BE0Du, 0x7CDCEFB7u, 0x0BDBDF21u, 0x86D3D2D4u, 0xF1D4E242u,
    0x68DDB3F8u, 0x1FDA836Eu, 0x81BE16CDu, 0xF6B9265Bu, 0x6FB077E1u, 0x18B74777u,
    0x88085AE6u, 0xFF0F6A70u, 0x66063BCAu, 0x11010B5Cu, 0x8F659EFFu, 0xF862AE69u,
    0x616BFFD3u, 0x166CCF45u, 0xA00AE278u, 0xD70DD2EEu, 0x4E048354u, 0x3903B3C2u,
    0xA7672661u, 0xD06016F7u, 0x4969474Du, 0x3E6E77DBu, 0xAED16A4Au, 0xD9D65ADCu,
    0x40DF0B66u, 0x37D83BF0u, 0xA9BCAE53u, 0xDEBB9EC5u, 0x47B2CF7Fu, 0x30B5FFE9u,
    0xBDBDF21Cu, 0xCABAC28Au, 0x53B39330u, 0x24B4A3A6u, 0xBAD03605u, 0xCDD70693u,
    0x54DE5729u, 0x23D967BFu, 0xB3667A2Eu, 0xC4614AB8u, 0x5D681B02u, 0x2A6F2B94u,
    0xB40BBE37u, 0xC30C8EA1u, 0x5A05DF1Bu, 0x2D02EF8Du
};

/* ------------------------------------------------------------------ CRC-32 (sect. 3) */

uint32_t asn_crc32(const uint8_t *p, size_t n) {
  uint32_t crc = 0xFFFFFFFFu; /* initial value */
  size_t i;
  for (i = 0; i < n; i++) crc = (crc >> 8) ^ ASN_CRC_ENTRY((crc ^ p[i]) & 0xFFu);
  return crc ^ 0xFFFFFFFFu; /* final XOR */
}

/* ------------------------------------------------------------------ COBS (sect. 2) */

size_t asn_cobs_encode(const uint8_t *in, size_t n, uint8_t *out) {
  size_t code_at = 0, o = 1, i; /* where the current block's code goes; next free byte */
  uint8_t code = 1;             /* 1 + the data bytes of the current block */
  for (i = 0; i < n; i++) {
    if (in[i] != 0) {
      out[o++] = in[i];
      if (++code < 0xFFu) continue; /* a block holds 254 data bytes at most */
    }
    out[code_at] = code; /* close the block: at a zero, or when full (code 0xFF) */
    code_at = o++;
    code = 1;
  }
  out[code_at] = code; /* the final block, possibly empty (code 0x01) */
  return o;
}

/* The decoded length of the n bytes, or -1 if they are not valid COBS; writes nothing. */
static long cobs_length(const uint8_t *in, size_t n) {
  size_t i = 0, o = 0, k;
  while (i < n) {
    uint8_t code = in[i++];
    if (code == 0 || (size_t)(code - 1u) > n - i) return -1; /* a zero, or past the end */
    for (k = 1; k < code; k++)
      if (in[i++] == 0) return -1;
    o += (size_t)(code - 1u);
    if (code != 0xFFu && i < n) o++; /* the zero a short block stands for */
  }
  return (long)o;
}

long asn_cobs_decode(const uint8_t *in, size_t n, uint8_t *out) {
  size_t i = 0, o = 0, k;
  while (i < n) {
    uint8_t code = in[i++];
    if (code == 0 || (size_t)(code - 1u) > n - i) return -1; /* a zero, or past the end */
    for (k = 1; k < code; k++) {
      if (in[i] == 0) return -1;
      out[o++] = in[i++];
    }
    if (code != 0xFFu && i < n) out[o++] = 0;
  }
  return (long)o;
}

/* The COBS-encoded length of n bytes (without the delimiter), as asn_cobs_encode writes it. */
static size_t cobs_encoded_length(const uint8_t *in, size_t n) {
  size_t o = 1, i;
  uint8_t code = 1;
  for (i = 0; i < n; i++) {
    if (in[i] != 0) {
      o++;
      if (++code < 0xFFu) continue;
    }
    o++; /* the next block's code */
    code = 1;
  }
  return o;
}

/* ------------------------------------------------------------------ text (sect. 4, HELLO) */

/* Python's strict UTF-8 decoder (RFC 3629): no overlong form, no surrogate (U+D800-DFFF),
 * nothing above U+10FFFF, no lone or missing continuation byte. */
int asn_is_utf8(const uint8_t *p, size_t n) {
  size_t i = 0;
  while (i < n) {
    uint8_t b = p[i];
    uint8_t lo = 0x80u, hi = 0xBFu; /* the range of the second byte */
    size_t more, k;
    if (b < 0x80u) {
      i++;
      continue;
    }
    if (b >= 0xC2u && b <= 0xDFu) {
      more = 1;
    } else if (b >= 0xE0u && b <= 0xEFu) {
      more = 2;
      if (b == 0xE0u) lo = 0xA0u;      /* below: overlong (< U+0800) */
      else if (b == 0xEDu) hi = 0x9Fu; /* above: a surrogate */
    } else if (b >= 0xF0u && b <= 0xF4u) {
      more = 3;
      if (b == 0xF0u) lo = 0x90u;      /* below: overlong (< U+10000) */
      else if (b == 0xF4u) hi = 0x8Fu; /* above: beyond U+10FFFF */
    } else {
      return 0; /* a continuation byte, C0/C1 (overlong) or F5-FF */
    }
    if (more > n - i - 1u) return 0; /* cut short */
    if (p[i + 1] < lo || p[i + 1] > hi) return 0;
    for (k = 2; k <= more; k++)
      if (p[i + k] < 0x80u || p[i + k] > 0xBFu) return 0;
    i += more + 1u;
  }
  return 1;
}

static int is_alnum(uint8_t c) {
  return (c >= 'A' && c <= 'Z') || (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9');
}

/* 1 to 32 characters of A-Z a-z 0-9 . _ - (and + if plus), the first a letter or a digit. */
static int is_identifier(const uint8_t *p, size_t n, int plus) {
  size_t i;
  if (n < 1 || n > 32 || p == NULL || !is_alnum(p[0])) return 0;
  for (i = 1; i < n; i++) {
    uint8_t c = p[i];
    if (!is_alnum(c) && c != '.' && c != '_' && c != '-' && !(plus && c == '+')) return 0;
  }
  return 1;
}

int asn_is_model_identifier(const uint8_t *p, size_t n) { return is_identifier(p, n, 0); }

int asn_is_firmware_version(const uint8_t *p, size_t n) { return is_identifier(p, n, 1); }

/* ------------------------------------------------------------------ little-endian fields */

static uint16_t get_u16(const uint8_t *p) { /* unsigned shift: int may be 16 bits (AVR) */
  return (uint16_t)((unsigned)p[0] | ((unsigned)p[1] << 8));
}

static uint32_t get_u32(const uint8_t *p) {
  return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static uint64_t get_u64(const uint8_t *p) {
  return (uint64_t)get_u32(p) | ((uint64_t)get_u32(p + 4) << 32);
}

static void put_u16(uint8_t *p, uint16_t v) {
  p[0] = (uint8_t)v;
  p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v) {
  int k;
  for (k = 0; k < 4; k++) p[k] = (uint8_t)(v >> (8 * k));
}

static void put_u64(uint8_t *p, uint64_t v) {
  int k;
  for (k = 0; k < 8; k++) p[k] = (uint8_t)(v >> (8 * k));
}

/* ------------------------------------------------------------------ payload reader */

typedef struct {
  const uint8_t *p;
  size_t n, pos;
  int ok; /* 0 once a field ran past the end of the payload */
} reader;

/* The next len bytes, or NULL (and ok = 0) if fewer are left. */
static const uint8_t *take(reader *r, size_t len) {
  const uint8_t *at;
  if (!r->ok || len > r->n - r->pos) {
    r->ok = 0;
    return NULL;
  }
  at = r->p + r->pos;
  r->pos += len;
  return at;
}

static uint8_t rd_u8(reader *r) {
  const uint8_t *at = take(r, 1);
  return at ? at[0] : 0;
}

static uint16_t rd_u16(reader *r) {
  const uint8_t *at = take(r, 2);
  return at ? get_u16(at) : 0;
}

static uint32_t rd_u32(reader *r) {
  const uint8_t *at = take(r, 4);
  return at ? get_u32(at) : 0;
}

static float rd_f32(reader *r) { /* the binary32 of four little-endian bytes */
  uint32_t bits = rd_u32(r);
  float f;
  memcpy(&f, &bits, sizeof f);
  return f;
}

/* str: a u8 length L and L bytes of UTF-8 (sect. 3, Types). */
static asn_str rd_str(reader *r) {
  asn_str s;
  s.len = rd_u8(r);
  s.p = take(r, s.len);
  if (s.p != NULL && !asn_is_utf8(s.p, s.len)) r->ok = 0;
  if (s.p == NULL) s.len = 0;
  return s;
}

/* A count of at most limit (the protocol's and this build's). */
static uint8_t rd_count(reader *r, unsigned limit) {
  uint8_t n = rd_u8(r);
  if (n > limit) r->ok = 0;
  return r->ok ? n : 0;
}

static void rd_floats(reader *r, float *out, uint8_t n) {
  uint8_t i;
  for (i = 0; i < n; i++) out[i] = rd_f32(r);
}

#define DOF_LIMIT (ASN_MAX_DOFS < ASN_PROTOCOL_MAX_DOFS ? ASN_MAX_DOFS : ASN_PROTOCOL_MAX_DOFS)

static int known_type(uint8_t t) {
  switch (t) {
  case ASN_HELLO: case ASN_HELLO_REQUEST: case ASN_CONFIG_SET: case ASN_CONFIG_GET:
  case ASN_CONFIG: case ASN_CMD_TORQUE: case ASN_CMD_POSITION: case ASN_CMD_VELOCITY:
  case ASN_CMD_STOP: case ASN_CMD_RESET: case ASN_SAMPLE: case ASN_HEARTBEAT: case ASN_FAULT:
  case ASN_ACK: case ASN_TRIAL: case ASN_CURSOR: case ASN_PATIENT:
    return 1;
  default:
    return 0;
  }
}

static int known_key(uint8_t key) { return key >= ASN_KEY_SAMPLE_RATE_HZ && key <= ASN_KEY_STREAM; }

static int known_fault(uint8_t code) { return code >= 1 && code <= 6; } /* DeviceFault */

static int known_status(uint8_t s) { return s <= ASN_ACK_UNSUPPORTED; } /* AckStatus */

/* The payload layouts of sect. 4; 1 if the payload is exactly one of its type. */
static int decode_payload(reader *r, asn_message *m) {
  uint8_t i, j;
  switch (m->type) {
  case ASN_HELLO: {
    m->u.hello.rate_hz = rd_u16(r);
    m->u.hello.host_timeout_ms = rd_u16(r);
    m->u.hello.sensors = rd_u8(r);
    m->u.hello.commands = rd_u8(r);
    m->u.hello.name = rd_str(r);
    m->u.hello.firmware = rd_str(r);
    m->u.hello.n = rd_count(r, DOF_LIMIT);
    if (!r->ok || m->u.hello.n < 1) return 0; /* a device has 1 to 16 DOFs */
    for (i = 0; i < m->u.hello.n; i++) {
      asn_hello_dof *d = &m->u.hello.dofs[i];
      d->name = rd_str(r);
      d->torque_limit_nm = rd_f32(r);
      d->position_min_rad = rd_f32(r);
      d->position_max_rad = rd_f32(r);
      d->encoder_counts_per_rev = rd_u32(r);
      if (r->ok && !asn_is_model_identifier(d->name.p, d->name.len)) return 0;
    }
    if (!r->ok) return 0;
    return asn_is_model_identifier(m->u.hello.name.p, m->u.hello.name.len) &&
           asn_is_firmware_version(m->u.hello.firmware.p, m->u.hello.firmware.len);
  }
  case ASN_CONFIG_SET:
  case ASN_CONFIG:
    m->u.config.k = rd_count(r, ASN_MAX_CONFIG_ENTRIES);
    for (i = 0; i < m->u.config.k && r->ok; i++) {
      m->u.config.key[i] = rd_u8(r);
      m->u.config.value[i] = rd_f32(r);
      if (!known_key(m->u.config.key[i])) return 0; /* a known key */
      for (j = 0; j < i; j++)
        if (m->u.config.key[j] == m->u.config.key[i]) return 0; /* each key at most once */
    }
    return r->ok;
  case ASN_CMD_TORQUE:
  case ASN_CMD_VELOCITY:
    m->u.cmd.n = rd_count(r, DOF_LIMIT);
    rd_floats(r, m->u.cmd.value, m->u.cmd.n);
    return r->ok;
  case ASN_CMD_POSITION:
    m->u.position.n = rd_count(r, DOF_LIMIT);
    for (i = 0; i < m->u.position.n; i++) {
      m->u.position.position_rad[i] = rd_f32(r);
      m->u.position.speed_rad_s[i] = rd_f32(r);
    }
    return r->ok;
  case ASN_SAMPLE:
    m->u.sample.ack_seq = rd_u16(r);
    m->u.sample.status = rd_u32(r);
    m->u.sample.n = rd_count(r, DOF_LIMIT);
    for (i = 0; i < m->u.sample.n; i++) {
      m->u.sample.position_rad[i] = rd_f32(r);
      m->u.sample.velocity_rad_s[i] = rd_f32(r);
      m->u.sample.torque_nm[i] = rd_f32(r);
    }
    return r->ok;
  case ASN_FAULT:
    m->u.fault.code = rd_u8(r);
    m->u.fault.dof = rd_u8(r);
    m->u.fault.message = rd_str(r);
    return r->ok && known_fault(m->u.fault.code);
  case ASN_ACK:
    m->u.ack.seq = rd_u16(r);
    m->u.ack.type = rd_u8(r);
    m->u.ack.status = rd_u8(r);
    m->u.ack.reason = rd_str(r);
    /* the type answered must be one this side knows, as the Python decoder requires */
    return r->ok && known_type(m->u.ack.type) && known_status(m->u.ack.status);
  case ASN_TRIAL:
    m->u.trial.begin = rd_u8(r);
    if (m->u.trial.begin > 1) return 0; /* a flag is 0 or 1 */
    m->u.trial.n = rd_count(r, DOF_LIMIT);
    rd_floats(r, m->u.trial.target_rad, m->u.trial.n);
    return r->ok;
  case ASN_CURSOR:
    m->u.cursor.n = rd_count(r, DOF_LIMIT);
    for (i = 0; i < m->u.cursor.n; i++) rd_floats(r, m->u.cursor.rows[i], 4);
    return r->ok;
  case ASN_PATIENT:
    m->u.patient.length = rd_u16(r);
    m->u.patient.json = take(r, m->u.patient.length);
    if (m->u.patient.json == NULL) m->u.patient.length = 0;
    return r->ok && m->u.patient.length <= ASN_MAX_PATIENT_JSON &&
           asn_is_utf8(m->u.patient.json, m->u.patient.length);
  default: /* HELLO_REQUEST, CONFIG_GET, CMD_STOP, CMD_RESET, HEARTBEAT: empty */
    return 1;
  }
}

/* ------------------------------------------------------------------ decoding (sect. 2) */

asn_decode_result asn_decode(const uint8_t *wire, size_t n, uint8_t *body, size_t body_cap,
                             asn_message *msg) {
  size_t cap = body_cap < ASN_MAX_FRAME_BYTES ? body_cap : ASN_MAX_FRAME_BYTES;
  size_t len;
  long decoded;
  reader r;
  if (n == 0) return ASN_DECODE_EMPTY;
  decoded = cobs_length(wire, n); /* check 1: COBS, before anything is written */
  if (decoded < 0) return ASN_DECODE_COBS;
  len = (size_t)decoded;
  if (len < ASN_MIN_BODY_BYTES || len > cap) return ASN_DECODE_LENGTH; /* check 2 */
  (void)asn_cobs_decode(wire, n, body);
  if (asn_crc32(body, len - ASN_CRC_BYTES) != get_u32(body + len - ASN_CRC_BYTES))
    return ASN_DECODE_CRC; /* check 3 */
  if (body[0] != ASN_PROTOCOL_VERSION) return ASN_DECODE_VERSION; /* check 4 */
  memset(msg, 0, sizeof *msg);
  msg->type = body[1];
  msg->seq = get_u16(body + 2);
  msg->time_us = get_u64(body + 4);
  if (!known_type(msg->type)) return ASN_DECODE_TYPE; /* check 5 */
  r.p = body + ASN_HEADER_BYTES;
  r.n = len - ASN_MIN_BODY_BYTES;
  r.pos = 0;
  r.ok = 1;
  /* check 6: the layout of the type, and no byte left over */
  if (!decode_payload(&r, msg) || !r.ok || r.pos != r.n) return ASN_DECODE_PAYLOAD;
  return ASN_DECODE_OK;
}

/* ------------------------------------------------------------------ encoding */

typedef struct {
  uint8_t *p;
  size_t cap, pos;
  int ok; /* 0 once a field did not fit */
} writer;

static uint8_t *room(writer *w, size_t len) {
  uint8_t *at;
  if (!w->ok || len > w->cap - w->pos) {
    w->ok = 0;
    return NULL;
  }
  at = w->p + w->pos;
  w->pos += len;
  return at;
}

static void wr_u8(writer *w, uint8_t v) {
  uint8_t *at = room(w, 1);
  if (at) at[0] = v;
}

static void wr_u16(writer *w, uint16_t v) {
  uint8_t *at = room(w, 2);
  if (at) put_u16(at, v);
}

static void wr_u32(writer *w, uint32_t v) {
  uint8_t *at = room(w, 4);
  if (at) put_u32(at, v);
}

static void wr_f32(writer *w, float f) { /* the four bytes of the binary32, little-endian */
  uint32_t bits;
  memcpy(&bits, &f, sizeof bits);
  wr_u32(w, bits);
}

static void wr_bytes(writer *w, const uint8_t *p, size_t len) {
  uint8_t *at;
  size_t i;
  if (len > 0 && p == NULL) {
    w->ok = 0;
    return;
  }
  at = room(w, len);
  if (at)
    for (i = 0; i < len; i++) at[i] = p[i];
}

static void wr_str(writer *w, asn_str s) { /* the caller checked the text */
  wr_u8(w, s.len);
  wr_bytes(w, s.p, s.len);
}

static void wr_floats(writer *w, const float *v, uint8_t n) {
  uint8_t i;
  for (i = 0; i < n; i++) wr_f32(w, v[i]);
}

static int utf8_str(asn_str s) { return (s.len == 0 || s.p != NULL) && asn_is_utf8(s.p, s.len); }

/* The payload of m (sect. 4); 0 if m breaks its type's rules. */
static int encode_payload(writer *w, const asn_message *m) {
  uint8_t i, j;
  switch (m->type) {
  case ASN_HELLO:
    if (m->u.hello.n < 1 || m->u.hello.n > DOF_LIMIT) return 0;
    if (!asn_is_model_identifier(m->u.hello.name.p, m->u.hello.name.len) ||
        !asn_is_firmware_version(m->u.hello.firmware.p, m->u.hello.firmware.len))
      return 0;
    wr_u16(w, m->u.hello.rate_hz);
    wr_u16(w, m->u.hello.host_timeout_ms);
    wr_u8(w, m->u.hello.sensors);
    wr_u8(w, m->u.hello.commands);
    wr_str(w, m->u.hello.name);
    wr_str(w, m->u.hello.firmware);
    wr_u8(w, m->u.hello.n);
    for (i = 0; i < m->u.hello.n; i++) {
      const asn_hello_dof *d = &m->u.hello.dofs[i];
      if (!asn_is_model_identifier(d->name.p, d->name.len)) return 0;
      wr_str(w, d->name);
      wr_f32(w, d->torque_limit_nm);
      wr_f32(w, d->position_min_rad);
      wr_f32(w, d->position_max_rad);
      wr_u32(w, d->encoder_counts_per_rev);
    }
    return 1;
  case ASN_CONFIG_SET:
  case ASN_CONFIG:
    if (m->u.config.k > ASN_MAX_CONFIG_ENTRIES) return 0;
    wr_u8(w, m->u.config.k);
    for (i = 0; i < m->u.config.k; i++) {
      if (!known_key(m->u.config.key[i])) return 0;
      for (j = 0; j < i; j++)
        if (m->u.config.key[j] == m->u.config.key[i]) return 0;
      wr_u8(w, m->u.config.key[i]);
      wr_f32(w, m->u.config.value[i]);
    }
    return 1;
  case ASN_CMD_TORQUE:
  case ASN_CMD_VELOCITY:
    if (m->u.cmd.n > DOF_LIMIT) return 0;
    wr_u8(w, m->u.cmd.n);
    wr_floats(w, m->u.cmd.value, m->u.cmd.n);
    return 1;
  case ASN_CMD_POSITION:
    if (m->u.position.n > DOF_LIMIT) return 0;
    wr_u8(w, m->u.position.n);
    for (i = 0; i < m->u.position.n; i++) {
      wr_f32(w, m->u.position.position_rad[i]);
      wr_f32(w, m->u.position.speed_rad_s[i]);
    }
    return 1;
  case ASN_SAMPLE:
    if (m->u.sample.n > DOF_LIMIT) return 0;
    wr_u16(w, m->u.sample.ack_seq);
    wr_u32(w, m->u.sample.status);
    wr_u8(w, m->u.sample.n);
    for (i = 0; i < m->u.sample.n; i++) {
      wr_f32(w, m->u.sample.position_rad[i]);
      wr_f32(w, m->u.sample.velocity_rad_s[i]);
      wr_f32(w, m->u.sample.torque_nm[i]);
    }
    return 1;
  case ASN_FAULT:
    if (!known_fault(m->u.fault.code) || !utf8_str(m->u.fault.message)) return 0;
    wr_u8(w, m->u.fault.code);
    wr_u8(w, m->u.fault.dof);
    wr_str(w, m->u.fault.message);
    return 1;
  case ASN_ACK:
    /* any type code: a device answers an unknown code with that code (sect. 5) */
    if (!known_status(m->u.ack.status) || !utf8_str(m->u.ack.reason)) return 0;
    wr_u16(w, m->u.ack.seq);
    wr_u8(w, m->u.ack.type);
    wr_u8(w, m->u.ack.status);
    wr_str(w, m->u.ack.reason);
    return 1;
  case ASN_TRIAL:
    if (m->u.trial.begin > 1 || m->u.trial.n > DOF_LIMIT) return 0;
    wr_u8(w, m->u.trial.begin);
    wr_u8(w, m->u.trial.n);
    wr_floats(w, m->u.trial.target_rad, m->u.trial.n);
    return 1;
  case ASN_CURSOR:
    if (m->u.cursor.n > DOF_LIMIT) return 0;
    wr_u8(w, m->u.cursor.n);
    for (i = 0; i < m->u.cursor.n; i++) wr_floats(w, m->u.cursor.rows[i], 4);
    return 1;
  case ASN_PATIENT:
    if (m->u.patient.length > ASN_MAX_PATIENT_JSON) return 0;
    if (m->u.patient.length > 0 &&
        (m->u.patient.json == NULL || !asn_is_utf8(m->u.patient.json, m->u.patient.length)))
      return 0;
    wr_u16(w, m->u.patient.length);
    wr_bytes(w, m->u.patient.json, m->u.patient.length);
    return 1;
  case ASN_HELLO_REQUEST:
  case ASN_CONFIG_GET:
  case ASN_CMD_STOP:
  case ASN_CMD_RESET:
  case ASN_HEARTBEAT:
    return 1; /* empty */
  default:
    return 0; /* an unknown type */
  }
}

size_t asn_encode(const asn_message *msg, uint8_t *body, size_t body_cap, uint8_t *out,
                  size_t out_cap) {
  writer w;
  uint8_t *hdr;
  size_t len, wire;
  w.p = body;
  w.cap = body_cap < ASN_MAX_FRAME_BYTES ? body_cap : ASN_MAX_FRAME_BYTES; /* sect. 2 */
  w.pos = 0;
  w.ok = 1;
  hdr = room(&w, ASN_HEADER_BYTES); /* sect. 3: version, type, seq, time_us */
  if (hdr == NULL) return 0;
  hdr[0] = ASN_PROTOCOL_VERSION;
  hdr[1] = msg->type;
  put_u16(hdr + 2, msg->seq);
  put_u64(hdr + 4, msg->time_us);
  if (!encode_payload(&w, msg) || !w.ok) return 0;
  len = w.pos;
  wr_u32(&w, asn_crc32(body, len)); /* the CRC of header and payload, little-endian */
  if (!w.ok) return 0;
  len = w.pos;
  wire = cobs_encoded_length(body, len);
  if (wire + 1u > out_cap) return 0;
  (void)asn_cobs_encode(body, len, out);
  out[wire] = 0x00; /* the delimiter */
  return wire + 1u;
}

/* ------------------------------------------------------------------ the receiver (sect. 2) */

void asn_rx_init(asn_rx *rx, uint8_t *buf, size_t cap) {
  rx->buf = buf;
  rx->cap = cap;
  rx->len = 0;
  rx->skip = 0;
  rx->held = 0;
}

int asn_rx_push(asn_rx *rx, uint8_t byte) {
  if (rx->held) { /* the frame returned last time is done with */
    rx->held = 0;
    rx->len = 0;
  }
  if (byte != 0x00) {
    if (rx->len < rx->cap) rx->buf[rx->len++] = byte;
    else rx->skip = 1; /* longer than any frame taken: discard up to the next 0x00 */
    return 0;
  }
  if (rx->skip) { /* the end of an over-long run: one bad frame */
    rx->skip = 0;
    rx->len = 0;
    return -1;
  }
  if (rx->len == 0) return 0; /* an idle delimiter (sect. 1) */
  rx->held = 1;
  return 1;
}
