/* The device application: the protocol's device behaviour (docs/protocol.md sect. 5) over the
 * codec (asn_protocol.h), the safety state machine (asn_safety.h) and a board's HAL (asn_hal.h),
 * driven by a fixed-rate loop.
 *
 * A board fills one asn_board with what it is, calls asn_device_init() and then
 * asn_device_run() (which never returns), or its own loop of asn_device_poll() and
 * asn_device_tick() at the sample rate.
 */
#ifndef ASN_DEVICE_H
#define ASN_DEVICE_H

#include <stdint.h>

#include "asn_protocol.h"
#include "asn_safety.h"

#ifndef ASN_RX_BYTES
#define ASN_RX_BYTES ASN_MAX_WIRE_BYTES /* the longest encoded frame the device takes */
#endif
#ifndef ASN_BAD_FRAMES_MAX
#define ASN_BAD_FRAMES_MAX 16 /* the largest bad_frames_limit a board may set */
#endif
#ifndef ASN_TX_BODY_BYTES
#define ASN_TX_BODY_BYTES 512 /* the longest body the device sends (its HELLO) */
#endif

/* What the board is (constant). */
typedef struct {
  const char *name;       /* HELLO name: a model identifier, e.g. "elbow-exo" */
  const char *firmware;   /* HELLO firmware: a version, e.g. "asneeded-fw-0.1.0+posix" */
  uint8_t sensors;        /* HELLO sensors mask (ASN_SENSOR_*) */
  uint8_t commands;       /* HELLO commands mask: ASN_COMMAND_TORQUE or ASN_COMMAND_VELOCITY */
  uint8_t n_dofs;         /* 1 to ASN_MAX_DOFS */
  const char *dof_name[ASN_MAX_DOFS];
  float torque_limit_nm[ASN_MAX_DOFS];  /* the actuator's torque, N·m (HELLO; a velocity drive: the most it exerts) */
  float speed_limit_rad_s[ASN_MAX_DOFS]; /* a velocity drive: its top joint speed, rad/s (a faster
                                            CMD_VELOCITY is clamped to it); a torque drive: unused */
  float position_min_rad[ASN_MAX_DOFS], position_max_rad[ASN_MAX_DOFS];
  float position_offset_rad[ASN_MAX_DOFS]; /* the angle at encoder count 0 */
  uint32_t encoder_counts_per_rev[ASN_MAX_DOFS];
  float velocity_max_rad_s[ASN_MAX_DOFS];  /* the device's own speed limit */
  float jump_speed_rad_s;                  /* an angle change faster than this in one tick is ENCODER_JUMP */
  float fade_time_s;                       /* linear fade to zero on a fault */
  float thermal_continuous_nm, thermal_capacity_nm2s; /* i2t (inf: off) */
  uint16_t rate_hz;                        /* default SAMPLE_RATE_HZ */
  uint16_t max_rate_hz;                    /* the most this board can do */
  float host_timeout_s;                    /* default HOST_TIMEOUT_S */
  uint8_t bad_frames_limit;                /* this many within 1 s: FAULT BAD_FRAMES (10; at most ASN_BAD_FRAMES_MAX) */
} asn_board;

/* Counters, for tests and the board's log. */
typedef struct {
  uint32_t frames_in, bad_frames, frames_out, ticks, late_ticks, missed_ticks;
} asn_counters;

typedef struct {
  const asn_board *board;
  /* configuration in force */
  float rate_hz, host_timeout_s, torque_limit_nm;
  uint8_t stream;
  /* link */
  uint8_t link_up;           /* a valid host frame since reset: streaming and the watchdog armed */
  uint64_t last_rx_us;       /* the host's last valid frame */
  uint16_t tx_seq, ack_seq;
  uint8_t host_timeout_latched, device_fault_latched, motors_enabled;
  uint8_t fault_sent;        /* the FAULT of the current latch was sent */
  float command[ASN_MAX_DOFS];
  /* sensors */
  float pos[ASN_MAX_DOFS], vel[ASN_MAX_DOFS], out[ASN_MAX_DOFS];
  uint8_t have_pos;
  uint64_t last_tick_us;     /* the previous tick (the velocity estimate's and ENCODER_JUMP's dt) */
  /* safety */
  asn_limits limits[ASN_MAX_DOFS];
  asn_safety safety[ASN_MAX_DOFS];
  /* the times of the last bad frames (a ring), for the sliding one-second window */
  uint64_t bad_times_us[ASN_BAD_FRAMES_MAX];
  uint8_t bad_next, bad_count;
  /* fixed-rate loop */
  uint64_t next_tick_us;
  asn_counters counters;
  /* buffers */
  uint8_t rx_buf[ASN_RX_BYTES];
  asn_rx rx;
} asn_device;

void asn_device_init(asn_device *d, const asn_board *board);
/* Read what the host sent and answer it (call often; asn_device_run does). */
void asn_device_poll(asn_device *d, uint64_t now_us);
/* One tick: read the sensors, check safety, command the motors, send a SAMPLE. */
void asn_device_tick(asn_device *d, uint64_t now_us);
/* The fixed-rate loop: tick k is due at t0 + k / rate_hz; between ticks it polls the serial port
 * and idles. A tick more than one period late is counted late; when several periods have
 * passed, all but the last are counted missed (no burst of SAMPLEs). Never returns. */
void asn_device_run(asn_device *d);

#endif
